"""Alembic environment of the store; see migrate.py for how it is run."""

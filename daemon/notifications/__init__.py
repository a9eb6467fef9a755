"""Notifications that reach people: alerts and health events through apprise, never lost.

channels.py reads the notification URLs (secrets: from a file or the environment,
masked everywhere) and the `[notify]` configuration; outbox.py keeps every message
until each channel has taken it, retrying with backoff; health.py finds the
health events (scanner unreachable for N cycles, a scan with far fewer points than
usual). The daemon hands them alerts and cycle outcomes (scheduler.py).
"""

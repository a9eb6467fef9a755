"""Notifications that reach people: alerts and health events through apprise, never lost.

channels.py reads the notification URLs (secrets: from a file or the environment,
masked everywhere) and the `[notify]` configuration; outbox.py keeps every message
until each channel has taken it, retrying with backoff. The daemon posts the
store's new, escalated and cleared alerts (scheduler.py; the health alerts are
store/health.py's).
"""

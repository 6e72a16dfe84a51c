"""A live session: the robot asks a real person, and every answer is kept (issue 8).

:mod:`biteask.live.log` is the session's crash-safe, event-sourced SQLite log.
"""

from biteask.live.log import LOG_SCHEMA, Event, SessionLog

__all__ = ["LOG_SCHEMA", "Event", "SessionLog"]

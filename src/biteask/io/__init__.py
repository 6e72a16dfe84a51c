"""Files that must survive: JSON Lines, the decision log, locks, SQLite stores."""

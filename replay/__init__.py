"""Reading ridelog MCAP logs: validation, summaries, and the streaming replay through the estimators."""

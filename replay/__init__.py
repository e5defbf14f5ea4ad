"""Reading ridelog MCAP logs: validation, summaries, and streaming replay."""

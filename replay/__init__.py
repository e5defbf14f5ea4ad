"""Reading ridelog MCAP logs: validation, summaries, and (issue 3) streaming replay."""

"""Road models shared by the estimators: the road priors of eq (33) and ISO 8608 (`prior`) and the rear road as
the front's delayed by L / v, eq (30), through a Padé approximation (`delay`)."""

"""The studies' information bounds: what no estimator fed a log's data can beat.

- `pcrlb`: the posterior Cramér-Rao bound of a linear plant with the camera linearised at the truth
  (`pcrlb`), and with constant vehicle parameters unknown (`pcrlb_with_parameters`);
- `accelerometer`: the recorder's model of an accelerometer-only log (`AccelerometerModel`);
- `accelerometer_parameters`: the same with vehicle parameters, and the delay's speed, in the state;
- `wheel_state`: the best linear estimator of a wheel-state log;
- `generating`: the bound of the model that generated a study's logs, as the studies report it;
- `common`: what they share (the camera's information, the covariance updates, the recorder's truth).

Nothing is imported here: `from ridelog.studies.bounds.generating import generating_bound`.
"""

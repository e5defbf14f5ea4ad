"""Self-calibration of W_A, M_B, I_yy from the log: `kinetic-adaptive` on the camera filter (`adaptive`) and
`kinetic-full-adaptive` on the whole model (`full_adaptive`). The log buffered with its schedule (`buffered_log`),
the filter-error calibration and its checkpoints (`filter_error`, `checkpoints`), the filter passes in Python with
the consider variant (`consider`) and the whole-log smoother (`whole_log`), the same runs laid out for one
compiled call (`plan`, `kernels`), and kinetic-full's runs at a parameter vector (`whitened_run`)."""

"""Self-calibration of W_A, M_B, I_yy from the log: `kinetic-adaptive` on the camera filter (`adaptive`) and
`kinetic-full-adaptive` on the whole model (`full_adaptive`). The log buffered with its schedule (`buffered_log`),
the filter pass in Python with the consider variant (`consider`), the same runs laid out for one compiled call
(`plan`, `kernels`), and the expanding windows of the parameter history (`checkpoints`)."""

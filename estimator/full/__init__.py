"""`kinetic-full`: the whole half-car, v, the accelerometer biases and the road under each wheel in the state, the
wheel accelerometers as measurements. Settings (`config`), the continuous model (`model`), the rear road's
register of front-road samples (`register`), the frame interval as one precomputed step (`tables`), the compiled
passes (`kernels`) and the filter (`kinetic_full`)."""

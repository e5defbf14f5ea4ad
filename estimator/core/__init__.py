"""The shared filter core: the linear plant of eq (21) and its exact discretisation (`plant`), the propagation
schedule through the wheel samples (`schedule`), the camera measurement of eq (28) and the iterated update
(`kernels`, `measurement`), the usable observations of a frame (`observations`) and the divergence rule
(`divergence`)."""

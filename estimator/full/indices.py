"""Where the states of `kinetic-full` live: the one place their indices are written.

Both of the filter's layouts (`model.StateLayout`, `register.RegisterLayout`) begin with the same head: the
half-car's eight states in FULL_STATE order (eq 17), v, the two accelerometer biases and the front road x01.
The Padé layout goes on with the delay's states and the rear road; the register's with the bridge b, which
ends its dense core, and then the ring of knots.

The compiled kernels (`estimator.full.kernels`, `estimator.full.register_kernels`) read these as constants: numba's on-disk cache keeps the
values they had when it compiled, and it notices edits to the kernels' own module only. After changing a value
here, clear the cache (the `__pycache__` directories' `*.nbi` / `*.nbc` files).

Pure Python, so the settings' check (`config.KineticFullConfig`) can import the layouts without numba.
"""

from __future__ import annotations

#: The half-car's states (`vehicle.halfcar.FULL_STATE`).
X1, X1_DOT, X2, X2_DOT, X_C, X_C_DOT, THETA, THETA_DOT = range(8)
HALFCAR = slice(X1, THETA_DOT + 1)
#: The half-car's velocities: the rows of eq (17) giving its accelerations (ẍ1, ẍ2, ẍ_c, θ̈), where its
#: process noise enters.
VELOCITIES = (X1_DOT, X2_DOT, X_C_DOT, THETA_DOT)
#: The rows of the wheels' accelerations ẍ1, ẍ2: what the accelerometers measure (plus their biases).
WHEEL_ACCELERATIONS = (X1_DOT, X2_DOT)
#: The wheel motion x_w of eq (22), (x1, ẋ1, x2, ẋ2).
WHEEL = (X1, X1_DOT, X2, X2_DOT)

V = 8  # the speed
BIAS_FRONT, BIAS_REAR = 9, 10  # the accelerometers' constant biases
ROAD_FRONT = 11  # x01, the road under the front wheel

#: The body state every estimator reports, eq (20): (x_c, ẋ_c, θ, θ̇, v).
BODY = (X_C, X_C_DOT, THETA, THETA_DOT, V)

#: The register layout's bridge residual b, the last state of its dense core; the core's size (the knots follow).
BRIDGE = 12
CORE = 13

__all__ = ["BIAS_FRONT", "BIAS_REAR", "BODY", "BRIDGE", "CORE", "HALFCAR", "ROAD_FRONT", "THETA", "THETA_DOT", "V",
           "VELOCITIES", "WHEEL", "WHEEL_ACCELERATIONS", "X1", "X1_DOT", "X2", "X2_DOT", "X_C", "X_C_DOT"]

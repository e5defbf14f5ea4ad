"""Colours and names shared by the recording and its blueprint."""

from __future__ import annotations

TRUTH = (235, 235, 235)
PALETTE = {
    "kinetic": (31, 119, 180),
    "kinematic": (255, 127, 14),
    "direct": (44, 160, 44),
}
_EXTRA = [(214, 39, 40), (148, 103, 189), (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34)]

STATE_LABELS = {
    "x_c": "bounce x_c [m]",
    "x_c_dot": "bounce rate ẋ_c [m/s]",
    "theta": "pitch θ [rad]",
    "theta_dot": "pitch rate θ̇ [rad/s]",
    "v": "forward speed v [m/s]",
}

#: States beyond the body an estimator may report (`kinetic-full`), with units, and the truth plotted
#: beside each where the recording has it.
EXTRA_STATE_LABELS = {
    "x1": "front wheel x1 [m]",
    "x1_dot": "front wheel rate ẋ1 [m/s]",
    "x2": "rear wheel x2 [m]",
    "x2_dot": "rear wheel rate ẋ2 [m/s]",
    "bias_front": "front accelerometer bias [m/s²]",
    "bias_rear": "rear accelerometer bias [m/s²]",
    "road_front": "road under the front tyre x01 [m]",
    "road_rear": "road under the rear tyre x02 [m]",
}
EXTRA_STATE_TRUTH = {"x1": "/truth/x1", "x1_dot": "/truth/x1_dot", "x2": "/truth/x2", "x2_dot": "/truth/x2_dot",
                     "road_front": "/road/front", "road_rear": "/road/rear"}

#: Parameters a self-calibrating estimator may estimate (eq 34), with units.
PARAMETER_LABELS = {
    "W_A": "W_A [m]",
    "M_B": "M_B [kg]",
    "I_yy": "I_yy [kg m²]",
    "K_f": "K_f [N/m]",
    "K_r": "K_r [N/m]",
    "C_f": "C_f [N s/m]",
    "C_r": "C_r [N s/m]",
}


def color(name: str, index: int = 0) -> tuple[int, int, int]:
    """The estimator's colour: fixed for the built-in ones, from a palette for the others."""
    return PALETTE.get(name, _EXTRA[index % len(_EXTRA)])


def faded(rgb: tuple[int, int, int], alpha: int = 110) -> tuple[int, int, int, int]:
    return (*rgb, alpha)

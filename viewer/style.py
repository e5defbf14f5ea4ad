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

"""What `register_kernels.register_pass` reads and returns, as named tuples (numba passes them as typed tuples):
the register's periodic model (`RegisterTables`, `of` a `register.PhaseSet`), the filter's state
(`RegisterState`) and the accelerometer rows (`AccelerometerRows`)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Rows(NamedTuple):
    """A block of rows per phase p (arrays stacked on p) as the tables hold it: its part on the core and its part
    on the phase's knots (`PhaseSet.F_cc`, `F_k`; `H_c`, `H_k`)."""

    core: np.ndarray  # (m, rows, CORE)
    knots: np.ndarray  # (m, rows, knots read)


class SpeedDerivative(NamedTuple):
    """A block's derivative in v per phase: coef on the logical columns cols (`PhaseSet.dF_cols`, `dF_coef`; zero
    unless the phases carry it)."""

    cols: np.ndarray  # (m, SPEED_TERMS) int64
    coef: np.ndarray  # (m, rows, SPEED_TERMS)


class StepTables(NamedTuple):
    """A step of the register's periodic model at each phase p (`register.PhaseSet`): the core rows F_p on the
    core and on the knots F_knots, the core's noise Q_p, whether the step ends with a shift, F_p's derivative in v."""

    F: Rows  # (m, CORE, CORE), (m, CORE, STEP_KNOTS)
    F_knots: np.ndarray  # (m, STEP_KNOTS) int64 logical knots
    Q_cc: np.ndarray  # (m, CORE, CORE)
    shift: np.ndarray  # (m,) bool
    dF: SpeedDerivative


class RowTables(NamedTuple):
    """The accelerometer rows at each phase: H on the core and on the knots H_knots, their derivative in v."""

    H: Rows  # (m, 2, CORE), (m, 2, ROW_KNOTS)
    H_knots: np.ndarray  # (m, ROW_KNOTS) int64 logical knots
    dH: SpeedDerivative


class RegisterTables(NamedTuple):
    """The register's periodic model as `register_pass` reads it (`of` a `register.PhaseSet`)."""

    step: StepTables
    rows: RowTables
    speed: float  # v_model: the v the phases are evaluated at
    carry: bool  # the derivatives in v carried (`PhaseSet.carries_speed`)

    @classmethod
    def of(cls, phases) -> RegisterTables:
        ph = phases
        step = StepTables(Rows(ph.F_cc, ph.F_k), ph.F_knots, ph.Q_cc, ph.shift, SpeedDerivative(ph.dF_cols, ph.dF_coef))
        rows = RowTables(Rows(ph.H_c, ph.H_k), ph.H_knots, SpeedDerivative(ph.dH_cols, ph.dH_coef))
        return cls(step, rows, ph.speed, ph.carries_speed)


class RegisterState(NamedTuple):
    """The register filter's state: the physical (x, P) (the core, the ring of knot slots, any static states),
    the ring's head and the sample phase."""

    x: np.ndarray
    P: np.ndarray
    head: int
    phase: int


class AccelerometerRows(NamedTuple):
    """The rows `register_pass` takes: before row j, steps[j] ≥ 0 steps of the model, then y[j] (NaN where a
    channel has no sample), each of variance r; white[j] receives its whitened innovations."""

    steps: np.ndarray  # (rows,) int64
    y: np.ndarray  # (rows, 2)
    variance: float  # r
    white: np.ndarray  # (rows, 2), written


__all__ = ["AccelerometerRows", "RegisterState", "RegisterTables", "RowTables", "Rows", "SpeedDerivative", "StepTables"]

"""Ground truth: the half-car model (17) driven by the road, discretised exactly, in blocks.

The truth is the 8-state model ṡ = A8 s + B8 x0 of vehicle.halfcar (generalized forces Q = 0,
Section 4) sampled at the internal rate. Between samples the road input is taken as linear
(first-order hold), for which the matrix-exponential discretisation is exact:

    s[k+1] = Φ s[k] + Γ0 x0[k] + Γ1 x0[k+1]

The recursion runs in modal coordinates (Φ = V Λ V⁻¹), where it is one scalar first-order filter
per mode, vectorised with scipy.signal.lfilter over a block of steps. Memory is one block.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from ridelog.recorder.roads import (
    DelayLine,
    MarkovRoadGenerator,
    bump_profile,
    iso8608_markov_parameters,
)
from ridelog.recorder.scenario import BumpRoad, FlatRoad, Iso8608Road, MarkovRoad, Scenario
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import HalfCarModel


@dataclass(frozen=True)
class TruthBlock:
    """Consecutive internal steps k (k = 0 is the start of the log; k < 0 is the run-in)."""

    k: np.ndarray  # (n,) int64 step indices
    t: np.ndarray  # (n,) seconds
    s_front: np.ndarray  # (n,) front tyre position along the road [m]
    road: np.ndarray  # (n, 2) x01, x02 [m]
    state: np.ndarray  # (n, 8) x1, ẋ1, x2, ẋ2, x_c, ẋ_c, θ, θ̇
    accel: np.ndarray  # (n, 4) ẍ1, ẍ2, ẍ_c, θ̈


class TruthSimulator:
    """Exact FOH stepping of the 8-state model, one lfilter per mode."""

    def __init__(self, model: HalfCarModel, dt: float) -> None:
        A, B = model.full_state_space
        Phi, self.gamma0, self.gamma1 = foh_discretize(A, B, dt)
        self.eigenvalues, self.modes = np.linalg.eig(Phi)
        self.modes_inv = np.linalg.inv(self.modes)

    def to_modal(self, s: np.ndarray) -> np.ndarray:
        return self.modes_inv @ s

    def step_block(
        self, z_prev: np.ndarray, u_prev: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """States after each input sample of u (n, 2), given the modal state z_prev and the
        input u_prev at the step before. Returns (states (n, 8), modal state of the last one)."""
        u_before = np.vstack((u_prev[None, :], u[:-1]))
        forcing = (u_before @ self.gamma0.T + u @ self.gamma1.T) @ self.modes_inv.T  # (n, 8)
        z = np.empty_like(forcing)
        for i, lam in enumerate(self.eigenvalues):
            z[:, i] = lfilter([1.0], [1.0, -lam], forcing[:, i], zi=[lam * z_prev[i]])[0]
        return (z @ self.modes.T).real, z[-1]


class RoadInputs:
    """Road heights under both tyres at the internal steps: front at s = v t, rear at s - L."""

    def __init__(self, scenario: Scenario, first_step: int, rng: np.random.Generator) -> None:
        road = scenario.road
        self.ds = scenario.speed * scenario.dt
        self.wheelbase = scenario.vehicle.wheelbase
        self._profile = None
        self._markov: MarkovRoadGenerator | None = None
        if isinstance(road, BumpRoad):
            self._profile = lambda s: bump_profile(s, road.height, road.width, road.start)
        elif isinstance(road, FlatRoad):
            self._profile = lambda s: np.zeros_like(s)
        else:
            if isinstance(road, MarkovRoad):
                sigma, a = road.sigma, road.a
            elif isinstance(road, Iso8608Road):
                sigma, a = iso8608_markov_parameters(road.iso_class, road.cutoff)
            else:  # pragma: no cover - the scenario schema admits no other kind
                raise TypeError(road)
            self._markov = MarkovRoadGenerator(sigma, a, self.ds, rng)
            self._delay = DelayLine(self.wheelbase / self.ds)
            self._delay.prime(self._markov.next(self._delay.whole + 1))  # road behind the rear tyre
        self._next_step = first_step

    def block(self, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s_front (n,), x0 (n, 2)) for the consecutive steps k, which must follow the last block."""
        if k[0] != self._next_step:
            raise ValueError("road blocks must be consecutive")
        self._next_step = int(k[-1]) + 1
        s_front = k * self.ds
        if self._profile is not None:
            front, rear = self._profile(s_front), self._profile(s_front - self.wheelbase)
        else:
            front = self._markov.next(k.size)
            rear = self._delay.process(front)
        return s_front, np.column_stack((front, rear))


def first_step(scenario: Scenario) -> int:
    """Index of the first simulated step: negative when the vehicle runs in before the log."""
    if scenario.initial.mode == "run-in":
        return -round(scenario.initial.run_in * scenario.internal_rate_hz)
    return 0


def simulate(scenario: Scenario, rng: np.random.Generator, block_steps: int) -> Iterator[TruthBlock]:
    """Truth blocks from the first simulated step (run-in included) to the end of the log.

    Log blocks are aligned on multiples of block_steps from k = 0; run-in blocks are not
    recorded but use the same road and dynamics.
    """
    model = HalfCarModel(scenario.vehicle)
    sim = TruthSimulator(model, scenario.dt)
    k0 = first_step(scenario)
    road = RoadInputs(scenario, k0, rng)
    z = None
    u_prev = None
    for start, stop in block_edges(k0, scenario.steps, block_steps):
        k = np.arange(start, stop, dtype=np.int64)
        s_front, u = road.block(k)
        if z is None:  # the very first step: the initial condition itself
            s0 = initial_state(scenario, model, u[0])
            z, u_prev = sim.to_modal(s0), u[0]
            rest, z = sim.step_block(z, u_prev, u[1:]) if k.size > 1 else (np.empty((0, 8)), z)
            states = np.vstack((s0[None, :], rest))
        else:
            states, z = sim.step_block(z, u_prev, u)
        u_prev = u[-1]
        q, q_dot = states[:, 0::2], states[:, 1::2]
        yield TruthBlock(
            k=k, t=k * scenario.dt, s_front=s_front, road=u, state=states,
            accel=model.accelerations(q, q_dot, u),
        )


def block_edges(first: int, end: int, block_steps: int) -> Iterator[tuple[int, int]]:
    """(start, stop) of each block: run-in blocks of block_steps from `first` up to 0 (the last one cut
    at 0), then log blocks of block_steps from 0 to `end` (the last one cut at `end`). Made one at a
    time, so that nothing grows with the duration (a list of every edge of a 10⁸ s log was 5.6 GB)."""
    edges = itertools.chain(range(first, 0, block_steps), range(0, end, block_steps), (end,))
    return itertools.pairwise(edges)


def initial_state(scenario: Scenario, model: HalfCarModel, x0: np.ndarray) -> np.ndarray:
    """s at the first simulated step: at rest on the road (equilibrium, run-in) or given."""
    if scenario.initial.mode == "state":
        return np.array(scenario.initial.state, dtype=float)
    s = np.zeros(8)
    s[0::2] = model.static_deflection(x0)
    return s


def block_steps_for(scenario: Scenario) -> int:
    """Steps in one flush interval (the recorder's block size)."""
    return max(1, math.floor(scenario.log.flush_interval * scenario.internal_rate_hz))

"""`kinetic-smoother`: an iterated extended Rauch-Tung-Striebel smoother over the kinetic model.

The replay has the whole log, so the estimate at a frame can use the frames after it too. Forward,
the kinetic IEKF runs as usual and each frame's prior, posterior, transition and measurement are
kept (a few hundred numbers per frame: memory grows with the frames, not the wheel samples). At the
end, the RTS backward pass (Rauch, Tung & Striebel 1965)

    G_k = P_k F_{k+1}ᵀ P̄_{k+1}⁻¹,  x^s_k = x_k + G_k (x^s_{k+1} − x̄_{k+1}),  P^s_k = P_k + G_k (P^s_{k+1} − P̄_{k+1}) G_kᵀ

gives smoothed estimates; then the camera measurement (28) is linearised again at the smoothed
trajectory and the forward and backward passes repeat (Gauss-Newton on the whole trajectory: the
iterated extended RTS smoother), `passes` times. The plant is linear, so F, the input term and Q of
each frame interval are exact and are reused in every pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ridelog.estimator.base import FrameReport, Observation
from ridelog.estimator.camera.iekf import KineticIEKF
from ridelog.estimator.core.measurement import measurement_function


@dataclass
class _FrameRecord:
    t: float
    F: np.ndarray  # transition from the previous frame (or the start)
    c: np.ndarray  # input term: x̄ = F x_prev + c
    Q: np.ndarray  # process noise over the interval
    z: np.ndarray  # measurements used (stacked X, Y)
    positions: np.ndarray  # their landmarks (m, 3)
    r_diag: np.ndarray
    report: FrameReport  # the forward filter's


class KineticSmoother(KineticIEKF):
    """Fixed-interval smoother: the kinetic IEKF forward, RTS backward, relinearised `passes` times."""

    name = "kinetic-smoother"
    offline = True  # its results exist only at the end of the log
    passes = 3

    def start(self, landmarks, camera, t0):
        super().start(landmarks, camera, t0)
        self._records: list[_FrameRecord] = []
        self._F = np.eye(5)
        self._x_start = self.x.copy()
        self._x_prev, self._P_prev = self.x, self.P

    def moved(self, dt: float, steps: int) -> None:
        F, _ = self.plant.transition(dt, steps)
        self._F = F @ self._F

    def update(self, frame: Observation) -> FrameReport:
        self.predict_to(frame.t)
        F, x_prior, P_prior = self._F, self.x, self.P
        report = super().update(frame)
        used = self.usable_observations(frame)
        self._records.append(_FrameRecord(
            t=frame.t, F=F, c=x_prior - F @ self._x_prev, Q=P_prior - F @ self._P_prev @ F.T,
            z=used.z, positions=self.landmarks.positions[used.landmarks],
            r_diag=self.measurement_noise(len(used.landmarks)), report=report,
        ))
        self._F = np.eye(5)
        self._x_prev, self._P_prev = self.x, self.P
        return report

    def finish(self) -> list[FrameReport]:
        """The smoothed reports, one per frame, in order."""
        if not self._records:
            return []
        P0 = np.diag(np.square(self.config.initial_sigma))
        linearise_at = [r.report.x for r in self._records]
        for _ in range(self.passes):
            priors, posts = self._forward(P0, linearise_at)
            smoothed = self._backward(priors, posts)
            linearise_at = [x for x, _ in smoothed]
        out = []
        for record, (x, P) in zip(self._records, smoothed):
            r = record.report
            out.append(FrameReport(t=r.t, x=x, P=P, innovation=r.innovation, nis=r.nis, dof=r.dof,
                                   iterations=self.passes, landmarks=r.landmarks, rejected=r.rejected,
                                   diverged=r.diverged, predicted_xy=r.predicted_xy))
        return out

    def _forward(self, P0, linearise_at):
        x, P = self._x_start, P0
        priors, posts = [], []
        for record, x_lin in zip(self._records, linearise_at):
            x_bar = record.F @ x + record.c
            P_bar = record.F @ P @ record.F.T + record.Q
            priors.append((x_bar, P_bar))
            if record.z.size:
                h, H = measurement_function(record.positions, self.camera, record.t)(x_lin)
                S = H @ P_bar @ H.T + np.diag(record.r_diag)
                K = np.linalg.solve(S, H @ P_bar).T
                x = x_bar + K @ (record.z - h - H @ (x_bar - x_lin))
                I_KH = np.eye(5) - K @ H
                P = I_KH @ P_bar @ I_KH.T + (K * record.r_diag) @ K.T
            else:
                x, P = x_bar, P_bar
            posts.append((x, 0.5 * (P + P.T)))
        return priors, posts

    def _backward(self, priors, posts):
        smoothed = [posts[-1]]
        for k in range(len(posts) - 2, -1, -1):
            x, P = posts[k]
            x_bar, P_bar = priors[k + 1]
            F = self._records[k + 1].F
            G = np.linalg.solve(P_bar, F @ P).T  # P F ᵀ P̄⁻¹ (P̄ symmetric)
            xs, Ps = smoothed[0]
            Ps_k = P + G @ (Ps - P_bar) @ G.T
            smoothed.insert(0, (x + G @ (xs - x_bar), 0.5 * (Ps_k + Ps_k.T)))
        return smoothed

"""Plain-Python reference versions of compiled estimator code, for the tests to compare with."""

from __future__ import annotations

import numpy as np

from ridelog.estimator.schedule import CARRIED, HeldStep, StepRun

EPS = 1e-12


def reference_schedule(t: float, started: bool, times: np.ndarray, bounds: np.ndarray, frame_t: np.ndarray):
    """The propagation schedule (estimator/schedule.py) written out sample by sample: per segment its
    steps, then the state times and input rows after each segment."""
    segments, t_after, input_after = [], [], []
    u = CARRIED
    for k in range(len(bounds) - 1):
        steps: list = []
        idx = list(range(int(bounds[k]), int(bounds[k + 1])))
        if idx and not started:  # the first sample is held back to the state time
            if times[idx[0]] > t + EPS:
                steps.append(HeldStep(float(times[idx[0]] - t), idx[0], float(times[idx[0]])))
                t = float(times[idx[0]])
            started = True
        while idx and times[idx[0]] <= t + EPS:  # at the state time: only the input
            u = idx.pop(0)
        run: list[int] = []
        run_step: list[float] = []
        for j in idx + [None]:  # runs of equal steps, a step of ~0 only moving the input
            step = None if j is None else float(times[j] - (times[run[-1]] if run else (times[j - 1] if j > idx[0] else t)))
            if run and (j is None or abs(step - run_step[-1]) >= EPS):
                dt = run_step[0]
                if dt > EPS:
                    steps.append(StepRun(dt, run[0], run[-1] + 1, u, float(times[run[-1]])))
                u, t = run[-1], float(times[run[-1]])
                run, run_step = [], []
            if j is not None:
                run.append(j)
                run_step.append(step)
        if frame_t[k] > t + EPS:  # a frame between samples: hold the input
            steps.append(HeldStep(float(frame_t[k] - t), u, float(frame_t[k])))
            t = float(frame_t[k])
        segments.append(steps)
        t_after.append(t)
        input_after.append(u)
    return segments, t_after, input_after

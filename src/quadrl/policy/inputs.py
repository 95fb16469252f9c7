"""What a learned actor reads at each step of a batch of flights: the observation, shifted by
the position integral where the policy flies with one (:mod:`quadrl.policy.integral`), and, for
the adaptive controller, the window of what came before (:mod:`quadrl.policy.history`).

One :class:`ActorInputs` serves the controller in flight
(:class:`quadrl.controllers.learned.LearnedController`) and the adaptive training's test flights
(:func:`quadrl.rl.train.score_adaptive`), so the order of the three steps (shift, fill the window
on the first step, push after acting) cannot differ between them. The training environment
(:mod:`quadrl.rl.adaptive`) builds its rows per vehicle, as its episodes restart one by one.
"""

from __future__ import annotations

import numpy as np

from quadrl.policy.history import HistoryWindow
from quadrl.policy.integral import DEFAULT_INTEGRAL, IntegralSettings, PositionIntegral


class ActorInputs:
    """The actor's input rows for ``n`` vehicles flying together from their first step.

    ``history``: the adaptive controller's window (control steps), None for the paper's
    single-observation policies. ``integral``: shift the position error by its integral, with
    ``settings`` (the policy's K, R, L). ``allocation``: the motor allocation whose estimated
    deficits end each row (a policy trained with ``allocation_input``), read as it holds them
    when the rows are built, i.e. before it re-scales this step's commands; None: no such columns."""

    def __init__(self, n: int, dt: float, *, history: int | None, integral: bool,
                 settings: IntegralSettings = DEFAULT_INTEGRAL, allocation=None):
        if allocation is not None and history is None:
            raise ValueError("the allocation's deficits are an input of the adaptive controller's window (history), not of a single observation")
        self.n = int(n)
        self.allocation = allocation
        self.integral = PositionIntegral(self.n, dt, settings) if integral else None
        self.window = HistoryWindow(self.n, history, dt) if history is not None else None
        self._first = True
        self._seen: np.ndarray | None = None

    @property
    def started(self) -> bool:
        """Whether these flights took a step since they began (the window then holds their past)."""
        return not self._first

    def rows(self, obs: np.ndarray) -> np.ndarray:
        """The rows the actor reads for the observations ``obs`` ``(n, 12)`` of this step; call
        :meth:`acted` with its action before the next step."""
        seen = obs if self.integral is None else self.integral.shift(np.asarray(obs, dtype=np.float64))
        if self.window is None:
            return seen
        if self._first:  # the first step of these flights: the window holds what is seen now
            self.window.reset(np.arange(self.n), seen)
            self._first = False
        self._seen = seen
        return self.window.inputs(seen, None if self.allocation is None else self.allocation.estimate)

    def acted(self, action: np.ndarray) -> None:
        """Remember the action taken on this step's rows (the window's next entry)."""
        if self.window is not None:
            self.window.push(self._seen, action)

"""A policy as an ONNX model, and a controller that flies one through onnxruntime.

The graph is built node by node with the ``onnx`` helper API (``Gemm``, ``Relu``, ``Tanh``, ``Clip``), so the
same policy always gives the same bytes, whatever the torch version (torch.onnx.export records
its own version and traced node names).

- input ``obs``: float32 ``[N, 12]``, the observation of SPEC 3;
- output ``action``: float32 ``[N, 4]``, the deterministic action ``tanh(mean)``, clipped to
  [-1, 1] (onnxruntime's ``Tanh`` can overshoot by an ulp);
- opset :data:`OPSET` (default domain), IR version :data:`IR_VERSION`;
- ``metadata_props``: ``quadrl.provenance`` (canonical JSON: controller, policy file sha256 and
  metadata, quadrl version, commit, the meaning of the observation and of the action), and for
  the cascade ``quadrl.velocity_gains`` (the velocity PID's gains file as JSON) and
  ``quadrl.control_rate_hz``. The cascade's graph is its policy: its outputs are velocity
  setpoints for that PID, which runs beside it (:class:`OnnxController` does that in Python; the
  C export carries it as code).

The position integral (on by default, as :class:`~quadrl.controllers.learned.LearnedController`
flies; :class:`~quadrl.policy.integral.PositionIntegral`) is the graph's state, explicit:

- inputs ``obs`` float32 ``[N, 12]`` (as above) and ``state`` float64 ``[N, 3]``, the integral
  ``I`` (m, world axes) after the previous step (zeros at the start of a flight);
- outputs ``action`` float32 ``[N, 4]`` (as above) and ``state_out`` float64 ``[N, 3]``, the
  integral after this step, to feed back as ``state`` at the next one. Inside: ``e = obs[:, 0:3]``
  in float64; ``I' = clip(I + where(|e| <= R, e (K dt), 0), -L, L)`` as numpy computes it (``|e|``
  summed x, y then z, one rounding per operation); the network reads ``obs`` with ``e`` replaced by
  ``float32(e + I')``. The constants (K, R, L, and dt = 1/40 s, the control period, baked in)
  are the Python ones; the doc string and ``metadata_props`` (``quadrl.position_integral``: the
  constants and the rule as JSON, ``quadrl.control_rate_hz``, and the provenance) say so. The
  cascade's velocity PID, beside the graph, reads ``obs`` unshifted.

The adaptive controller's window (:mod:`quadrl.policy.history`, ``K`` steps) is state too:

- input ``window`` float32 ``[N, 16 K + 1]``, zeros at the start of a flight, and output
  ``window_out``, to feed back at the next step: ``o_(t-1) .. o_(t-K)`` (12 each, newest first),
  ``a_(t-1) .. a_(t-K)`` (4 each), then a "started" flag (0 before the first step, 1 after);
- inside: ``o_t`` = the observation the network reads (shifted by the integral where the graph
  carries one); where the flag is 0 the window is taken as ``o_t`` ``K`` times and actions 0 (the
  first step, as :class:`~quadrl.policy.history.HistoryWindow`); the network reads ``o_t``, the
  window and the period ``float32(dt / 25 ms)`` (dt baked in, ``export(..., control_hz=...)``);
  ``window_out`` is ``o_t``, the window's first ``K - 1`` observations, the action, its first
  ``K - 1`` actions, and 1. The rule is in ``metadata_props`` (``quadrl.history_window``). With
  ``K = 0`` there is no window state: the network reads ``o_t`` and the period.

A policy whose file asks for a symmetry (:mod:`quadrl.policy.symmetry`, the shipped adaptive one)
runs its network on the input row and on each of its mirror images (``Gather`` of the columns,
``Mul`` by their signs), and its ``action`` is their average before the clip, as the Python
controller (the half turn: ``0.5 * (a + b[:, [2, 3, 0, 1]])``); ``quadrl.symmetry`` in
``metadata_props`` holds the tables and the rule. The window and the integral are the same; the graph reads and writes the same tensors.

A policy whose file asks for a motor allocation (:mod:`quadrl.policy.allocation`) has one more
state: input ``allocation`` float64 ``[N, 8]`` (the efficiency estimates ``e``, then the averaged
squared commands ``m``; ones at the start of a flight) and output ``allocation_out``, to feed back.
The network's clipped action (the one the window keeps) is re-scaled after the window's update and
``action`` is what the motors are sent; the float64 steps are
:meth:`~quadrl.policy.allocation.MotorAllocation.allocate`'s, one rounding each in its order, so the
state is the Python one bit for bit given the same action (``quadrl.motor_allocation`` in
``metadata_props``: the constants and the rule). ``export(..., allocation=False)`` leaves it out. A
policy trained with ``allocation_input`` also reads ``float32(1 - e)`` from that input, ``e`` its
first four columns as fed (before this step's update), after the period: the window row's last four
entries, as the Python controller builds them (``quadrl.history_window`` says ``allocation_input``).

``export(..., integral=False)`` writes the network alone (``obs`` -> ``action``, no state): the
controller ``quadrl.controllers.load(NAME, integral=False)`` flies, the file of before the integral
existed, byte for byte.

Why state in and out [chosen], rather than a stateless graph of the network with the integral left
to the deployer: the integral is part of the controller (its condition, clip, float64, and its
order: updated before the network reads it); left out, every deployer would re-implement it from
prose, the one piece no parity test could check. With the state explicit the file is the whole
controller, the graph stays a pure function (as ONNX needs: no state lives in a session), and the
tests replay flights through exactly what a user runs; the runtime only carries three doubles per
vehicle from one call to the next. The cost: dt is a constant of the graph (export again for
another rate), and the state is float64, which some accelerator runtimes lack.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from quadrl import __version__
from quadrl.controllers.base import Targets, check_observations
from quadrl.deploy.policy import (ACTION_SIZE, OBS_SIZE, ExportedPolicy, allocation_constants, allocation_rule,
                                  integral_constants, integral_rule, symmetry_constants, symmetry_rule, window_constants,
                                  window_rule, window_size)
from quadrl.policy.allocation import COMMAND_EPS, STATE_SIZE, YAW_PATTERN, AllocationSettings
from quadrl.policy.history import ACT_WIDTH, DEFICIT_WIDTH, OBS_WIDTH, period_entry
from quadrl.policy.integral import IntegralSettings
from quadrl.policy.symmetry import ELEMENTS, mirror_tables

OPSET = 17
"""ONNX operator set [chosen: Gemm-13, Relu-14, Tanh-13 and Clip-13 are all in it; onnxruntime >= 1.13 runs it]."""
IR_VERSION = 8
"""ONNX IR version matching :data:`OPSET` (so older runtimes load the file too)."""
INPUT, OUTPUT = "obs", "action"
PROVENANCE_KEY = "quadrl.provenance"
GAINS_KEY = "quadrl.velocity_gains"
RATE_KEY = "quadrl.control_rate_hz"
STATE_INPUT, STATE_OUTPUT = "state", "state_out"
"""The position integral: float64 ``[N, 3]`` in and out."""
INTEGRAL_KEY = "quadrl.position_integral"
WINDOW_INPUT, WINDOW_OUTPUT = "window", "window_out"
"""The adaptive controller's window: float32 ``[N, 16 K + 1]`` in and out."""
WINDOW_KEY = "quadrl.history_window"
ALLOCATION_INPUT, ALLOCATION_OUTPUT = "allocation", "allocation_out"
"""The motor allocation: float64 ``[N, 8]`` in and out (ones at the start of a flight)."""
ALLOCATION_KEY = "quadrl.motor_allocation"
SYMMETRY_KEY = "quadrl.symmetry"
"""The symmetry the graph averages its network over (:mod:`quadrl.policy.symmetry`), where it does."""


def _integral_nodes(helper, numpy_helper, dt_s: float, settings: IntegralSettings) -> tuple[list, list, str]:
    """Nodes and initializers that step the position integral (``STATE_INPUT`` -> ``STATE_OUTPUT``)
    and build the network's input, ``obs`` with ``e`` replaced by ``float32(e + I')``; returns
    (nodes, initializers, input name). The double arithmetic is numpy's (PositionIntegral.shift):
    ``|e| = sqrt((x*x + y*y) + z*z)``, the step ``e * (K * dt)`` added where ``|e| <= R`` (and
    the observed speed is within S, where the policy sets one; 0.0 elsewhere), then clipped."""
    from onnx import TensorProto

    def const(name, value, dtype=np.float64):
        return numpy_helper.from_array(np.array(value, dtype), name)

    initializers = [
        const("integral.axes", [1], np.int64), const("integral.e_starts", [0], np.int64),
        const("integral.e_ends", [3], np.int64), const("integral.rest_starts", [3], np.int64),
        const("integral.rest_ends", [OBS_SIZE], np.int64), const("integral.split", [1, 1, 1], np.int64),
        const("integral.radius_m", settings.radius_m),
        const("integral.gain_dt", settings.gain_per_s * dt_s),
        const("integral.zero", 0.0), const("integral.min", -settings.limit_m),
        const("integral.max", settings.limit_m),
    ]
    n = helper.make_node
    if settings.speed_m_s is None:
        inside = [n("LessOrEqual", ["integral.norm", "integral.radius_m"], ["integral.inside"], name="integral.inside")]
    else:
        initializers += [const("integral.u_starts", [6], np.int64), const("integral.u_ends", [9], np.int64),
                         const("integral.speed_m_s", settings.speed_m_s)]
        inside = _speed_condition_nodes(n)
    nodes = [
        *_norm_nodes(n, "e", "", "norm"),
        *inside,
        n("Mul", ["integral.e", "integral.gain_dt"], ["integral.step_full"], name="integral.step_full"),
        n("Where", ["integral.inside", "integral.step_full", "integral.zero"], ["integral.step"], name="integral.step"),
        n("Add", [STATE_INPUT, "integral.step"], ["integral.sum"], name="integral.sum"),
        n("Clip", ["integral.sum", "integral.min", "integral.max"], [STATE_OUTPUT], name="integral.clip"),
        n("Add", ["integral.e", STATE_OUTPUT], ["integral.shifted"], name="integral.shifted"),
        n("Cast", ["integral.shifted"], ["integral.shifted32"], name="integral.shifted_float", to=TensorProto.FLOAT),
        n("Slice", [INPUT, "integral.rest_starts", "integral.rest_ends", "integral.axes"], ["integral.rest"], name="integral.rest"),
        n("Concat", ["integral.shifted32", "integral.rest"], ["network.input"], name="network.input", axis=1),
    ]
    return nodes, initializers, "network.input"


def _norm_nodes(n, vector: str, prefix: str, norm: str) -> list:
    """Nodes that slice ``obs[V_starts:V_ends]`` (``vector`` V: ``e``, ``u``), cast it to double as
    ``integral.V`` and compute its length ``integral.NORM = sqrt((x*x + y*y) + z*z)`` (that order,
    as :class:`~quadrl.policy.integral.PositionIntegral` sums it; ``prefix`` keeps the products'
    names apart)."""
    from onnx import TensorProto

    v, p = f"integral.{vector}", f"integral.{prefix}"
    return [
        n("Slice", [INPUT, f"{v}_starts", f"{v}_ends", "integral.axes"], [f"{v}32"], name=f"{v}_slice"),
        n("Cast", [f"{v}32"], [v], name=f"{v}_double", to=TensorProto.DOUBLE),
        n("Split", [v, "integral.split"], [f"{v}x", f"{v}y", f"{v}z"], name=f"{v}_split", axis=1),
        *(n("Mul", [f"{v}{c}", f"{v}{c}"], [f"{p}{c}{c}"], name=f"{p}{c}{c}") for c in "xyz"),
        n("Add", [f"{p}xx", f"{p}yy"], [f"{p}xy"], name=f"{p}xy"),
        n("Add", [f"{p}xy", f"{p}zz"], [f"integral.{norm}2"], name=f"integral.{norm}2"),
        n("Sqrt", [f"integral.{norm}2"], [f"integral.{norm}"], name=f"integral.{norm}"),
    ]


def _speed_condition_nodes(n) -> list:
    """``integral.inside`` where the integral also has a speed condition: ``|e| <= R`` and
    ``|(u, v, w)| <= S``, the speed summed as ``|e|`` is, ``(u*u + v*v) + w*w`` in double (its
    constants ``integral.u_starts``, ``u_ends`` and ``speed_m_s`` are the caller's)."""
    return [
        n("LessOrEqual", ["integral.norm", "integral.radius_m"], ["integral.near"], name="integral.near"),
        *_norm_nodes(n, "u", "u", "speed"),
        n("LessOrEqual", ["integral.speed", "integral.speed_m_s"], ["integral.slow"], name="integral.slow"),
        n("And", ["integral.near", "integral.slow"], ["integral.inside"], name="integral.inside"),
    ]


def _window_nodes(helper, numpy_helper, history: int, dt_s: float, seen: str,
                  deficits: bool = False) -> tuple[list, list, str]:
    """Nodes and initializers that build the adaptive network's input from ``seen`` (the
    observation it reads) and the ``WINDOW_INPUT`` state, and with ``deficits`` the allocation's
    estimated deficits ``float32(1 - e)`` from the ``ALLOCATION_INPUT`` state last; returns (nodes,
    initializers, input name). :func:`_window_out_nodes` writes the next state."""
    from onnx import TensorProto

    def const(name, value, dtype=np.int64):
        return numpy_helper.from_array(np.array(value, dtype), name)

    n = helper.make_node
    k, obs_end, act_end = history, history * OBS_WIDTH, history * (OBS_WIDTH + ACT_WIDTH)
    initializers = [const("window.first", [0]), const("window.one", [1]), const("window.axes", [1]),
                    numpy_helper.from_array(period_entry(dt_s).reshape(1, 1), "window.period")]
    nodes = [  # the period as an [N, 1] column (Concat does not broadcast)
        n("Shape", [seen], ["window.seen_shape"], name="window.seen_shape"),
        n("Slice", ["window.seen_shape", "window.first", "window.one"], ["window.rows"], name="window.rows"),
        n("Concat", ["window.rows", "window.one"], ["window.column_shape"], name="window.column_shape", axis=0),
        n("Expand", ["window.period", "window.column_shape"], ["window.period_column"], name="window.period_column"),
    ]
    last = ["window.period_column"]
    if deficits:  # as numpy: (1.0 - e) in float64, then one rounding to float32
        initializers += [const("window.estimate_end", [DEFICIT_WIDTH]), numpy_helper.from_array(np.array(1.0), "window.one64")]
        nodes += [
            n("Slice", [ALLOCATION_INPUT, "window.first", "window.estimate_end", "window.one"], ["window.estimates"],
              name="window.estimates"),
            n("Sub", ["window.one64", "window.estimates"], ["window.deficits64"], name="window.deficits64"),
            n("Cast", ["window.deficits64"], ["window.deficits"], name="window.deficits", to=TensorProto.FLOAT),
        ]
        last.append("window.deficits")
    if k == 0:
        nodes.append(n("Concat", [seen, *last], ["window.input"], name="window.input", axis=1))
        return nodes, initializers, "window.input"
    initializers += [const("window.obs_end", [obs_end]), const("window.act_end", [act_end]),
                     const("window.state_end", [act_end + 1]), const("window.repeats", [1, k]),
                     numpy_helper.from_array(np.array(0.0, np.float32), "window.zero")]
    nodes += [
        n("Slice", [WINDOW_INPUT, "window.first", "window.obs_end", "window.axes"], ["window.past_obs"], name="window.past_obs"),
        n("Slice", [WINDOW_INPUT, "window.obs_end", "window.act_end", "window.axes"], ["window.past_act"], name="window.past_act"),
        n("Slice", [WINDOW_INPUT, "window.act_end", "window.state_end", "window.axes"], ["window.started"], name="window.started"),
        n("Greater", ["window.started", "window.zero"], ["window.is_started"], name="window.is_started"),
        n("Tile", [seen, "window.repeats"], ["window.first_obs"], name="window.first_obs"),  # the first step: o_t K times
        n("Where", ["window.is_started", "window.past_obs", "window.first_obs"], ["window.obs"], name="window.obs"),
        n("Where", ["window.is_started", "window.past_act", "window.zero"], ["window.act"], name="window.act"),
        n("Concat", [seen, "window.obs", "window.act", *last], ["window.input"], name="window.input", axis=1),
    ]
    return nodes, initializers, "window.input"


def _window_out_nodes(helper, numpy_helper, history: int, seen: str, action: str = OUTPUT) -> tuple[list, list]:
    """``WINDOW_OUTPUT``: ``seen`` and the network's ``action`` enter the window at the front, the
    oldest leave, the flag is 1."""
    n = helper.make_node
    k = history
    initializers = [numpy_helper.from_array(np.array([[1.0]], np.float32), "window.one_float")]
    nodes = [n("Expand", ["window.one_float", "window.column_shape"], ["window.started_out"], name="window.started_out")]
    parts_obs, parts_act = [seen], [action]
    if k > 1:
        initializers += [numpy_helper.from_array(np.array([(k - 1) * OBS_WIDTH], np.int64), "window.kept_obs_end"),
                         numpy_helper.from_array(np.array([(k - 1) * ACT_WIDTH], np.int64), "window.kept_act_end")]
        nodes += [
            n("Slice", ["window.obs", "window.first", "window.kept_obs_end", "window.axes"], ["window.kept_obs"], name="window.kept_obs"),
            n("Slice", ["window.act", "window.first", "window.kept_act_end", "window.axes"], ["window.kept_act"], name="window.kept_act"),
        ]
        parts_obs.append("window.kept_obs")
        parts_act.append("window.kept_act")
    nodes.append(n("Concat", [*parts_obs, *parts_act, "window.started_out"], [WINDOW_OUTPUT], name="window.out", axis=1))
    return nodes, initializers


def _allocation_nodes(helper, numpy_helper, dt_s: float, settings: AllocationSettings, command: str) -> tuple[list, list]:
    """Nodes and initializers that step the motor allocation (``ALLOCATION_INPUT`` ->
    ``ALLOCATION_OUTPUT``) on the network's clipped action ``command`` and write ``OUTPUT``, the
    re-scaled commands: :meth:`~quadrl.policy.allocation.MotorAllocation.allocate`'s float64
    operations in its order (the mean ``((h_1 + h_2) + (h_3 + h_4)) * 0.25``, the rates' square
    ``(p*p + q*q) + r*r``), so the state is the Python one bit for bit."""
    from onnx import TensorProto

    def const(name, value, dtype=np.float64):
        return numpy_helper.from_array(np.array(value, dtype), name)

    initializers = [
        const("allocation.axes", [1], np.int64), const("allocation.e_starts", [0], np.int64),
        const("allocation.e_ends", [4], np.int64), const("allocation.m_starts", [4], np.int64),
        const("allocation.m_ends", [8], np.int64), const("allocation.rate_starts", [9], np.int64),
        const("allocation.rate_ends", [12], np.int64), const("allocation.split4", [1, 1, 1, 1], np.int64),
        const("allocation.split3", [1, 1, 1], np.int64),
        const("allocation.one", 1.0), const("allocation.minus_one", -1.0), const("allocation.zero", 0.0),
        const("allocation.quarter", 0.25), const("allocation.eps", COMMAND_EPS),
        const("allocation.average", min(1.0, dt_s / settings.average_s)),  # as Python's min(1.0, dt / T)
        const("allocation.gain_dt", settings.gain_per_s * dt_s),
        const("allocation.gate2", settings.rate_gate * settings.rate_gate),
        const("allocation.floor", settings.floor),
    ]
    n = helper.make_node
    a = "allocation."
    excess, yaw_free = f"{a}excess", []
    if settings.yaw_free:  # excess - ((x1 - x2) + (x3 - x4)) * 0.25 * (+1, -1, +1, -1)
        initializers.append(const("allocation.yaw_pattern", YAW_PATTERN))
        excess = f"{a}excess_yaw_free"
        yaw_free = [
            n("Split", [f"{a}excess", f"{a}split4"], [f"{a}x1", f"{a}x2", f"{a}x3", f"{a}x4"], name=f"{a}excess_split", axis=1),
            n("Sub", [f"{a}x1", f"{a}x2"], [f"{a}x12"], name=f"{a}x12"),
            n("Sub", [f"{a}x3", f"{a}x4"], [f"{a}x34"], name=f"{a}x34"),
            n("Add", [f"{a}x12", f"{a}x34"], [f"{a}yaw_sum"], name=f"{a}yaw_sum"),
            n("Mul", [f"{a}yaw_sum", f"{a}quarter"], [f"{a}yaw"], name=f"{a}yaw"),
            n("Mul", [f"{a}yaw", f"{a}yaw_pattern"], [f"{a}yaw_part"], name=f"{a}yaw_part"),
            n("Sub", [f"{a}excess", f"{a}yaw_part"], [excess], name=f"{a}excess_yaw_free"),
        ]
    applied, banded = f"{a}e", []
    if settings.band:  # 1 - max(0, (1 - e) - band) / (1 - band)
        initializers += [const("allocation.band", settings.band), const("allocation.band_span", 1.0 - settings.band)]
        applied = f"{a}applied"
        banded = [
            n("Sub", [f"{a}one", f"{a}e"], [f"{a}deficit"], name=f"{a}deficit"),
            n("Sub", [f"{a}deficit", f"{a}band"], [f"{a}deficit_past"], name=f"{a}deficit_past"),
            n("Max", [f"{a}deficit_past", f"{a}zero"], [f"{a}deficit_kept"], name=f"{a}deficit_kept"),
            n("Div", [f"{a}deficit_kept", f"{a}band_span"], [f"{a}deficit_applied"], name=f"{a}deficit_applied"),
            n("Sub", [f"{a}one", f"{a}deficit_applied"], [applied], name=f"{a}applied"),
        ]
    nodes = [
        n("Cast", [command], [f"{a}a"], name=f"{a}a", to=TensorProto.DOUBLE),  # already in [-1, 1]
        n("Add", [f"{a}a", f"{a}one"], [f"{a}one_plus"], name=f"{a}one_plus"),
        n("Slice", [ALLOCATION_INPUT, f"{a}e_starts", f"{a}e_ends", f"{a}axes"], [f"{a}e_in"], name=f"{a}e_in"),
        n("Slice", [ALLOCATION_INPUT, f"{a}m_starts", f"{a}m_ends", f"{a}axes"], [f"{a}m_in"], name=f"{a}m_in"),
        n("Mul", [f"{a}one_plus", f"{a}one_plus"], [f"{a}squared"], name=f"{a}squared"),
        n("Sub", [f"{a}squared", f"{a}m_in"], [f"{a}m_gap"], name=f"{a}m_gap"),
        n("Mul", [f"{a}average", f"{a}m_gap"], [f"{a}m_step"], name=f"{a}m_step"),
        n("Add", [f"{a}m_in", f"{a}m_step"], [f"{a}m"], name=f"{a}m"),
        n("Add", [f"{a}m", f"{a}eps"], [f"{a}held"], name=f"{a}held"),
        n("Split", [f"{a}held", f"{a}split4"], [f"{a}h1", f"{a}h2", f"{a}h3", f"{a}h4"], name=f"{a}held_split", axis=1),
        n("Add", [f"{a}h1", f"{a}h2"], [f"{a}h12"], name=f"{a}h12"),
        n("Add", [f"{a}h3", f"{a}h4"], [f"{a}h34"], name=f"{a}h34"),
        n("Add", [f"{a}h12", f"{a}h34"], [f"{a}h_sum"], name=f"{a}h_sum"),
        n("Mul", [f"{a}h_sum", f"{a}quarter"], [f"{a}h_mean"], name=f"{a}h_mean"),
        n("Slice", [INPUT, f"{a}rate_starts", f"{a}rate_ends", f"{a}axes"], [f"{a}rates32"], name=f"{a}rates32"),
        n("Cast", [f"{a}rates32"], [f"{a}rates"], name=f"{a}rates", to=TensorProto.DOUBLE),
        n("Split", [f"{a}rates", f"{a}split3"], [f"{a}p", f"{a}q", f"{a}r"], name=f"{a}rates_split", axis=1),
        *(n("Mul", [f"{a}{c}", f"{a}{c}"], [f"{a}{c}{c}"], name=f"{a}{c}{c}") for c in "pqr"),
        n("Add", [f"{a}pp", f"{a}qq"], [f"{a}pq"], name=f"{a}pq"),
        n("Add", [f"{a}pq", f"{a}rr"], [f"{a}rate2"], name=f"{a}rate2"),
        n("LessOrEqual", [f"{a}rate2", f"{a}gate2"], [f"{a}steady"], name=f"{a}steady"),
        n("Where", [f"{a}steady", f"{a}gain_dt", f"{a}zero"], [f"{a}step"], name=f"{a}step"),
        n("Div", [f"{a}held", f"{a}h_mean"], [f"{a}ratio"], name=f"{a}ratio"),
        n("Sub", [f"{a}ratio", f"{a}one"], [f"{a}excess"], name=f"{a}excess"),
        *yaw_free,
        n("Mul", [f"{a}step", excess], [f"{a}change"], name=f"{a}change"),
        n("Sub", [f"{a}one", f"{a}change"], [f"{a}factor_raw"], name=f"{a}factor_raw"),
        n("Max", [f"{a}factor_raw", f"{a}zero"], [f"{a}factor"], name=f"{a}factor"),
        n("Mul", [f"{a}e_in", f"{a}factor"], [f"{a}e_stepped"], name=f"{a}e_stepped"),
        n("ReduceMax", [f"{a}e_stepped"], [f"{a}e_top"], name=f"{a}e_top", axes=[1], keepdims=1),
        n("Div", [f"{a}e_stepped", f"{a}e_top"], [f"{a}e_ratio"], name=f"{a}e_ratio"),
        n("Max", [f"{a}e_ratio", f"{a}floor"], [f"{a}e"], name=f"{a}e"),
        n("Concat", [f"{a}e", f"{a}m"], [ALLOCATION_OUTPUT], name=f"{a}out", axis=1),
        *banded,
        n("Sqrt", [applied], [f"{a}root"], name=f"{a}root"),
        n("Div", [f"{a}one_plus", f"{a}root"], [f"{a}scaled"], name=f"{a}scaled"),
        n("Sub", [f"{a}scaled", f"{a}one"], [f"{a}sent_raw"], name=f"{a}sent_raw"),
        n("Clip", [f"{a}sent_raw", f"{a}minus_one", f"{a}one"], [f"{a}sent"], name=f"{a}sent"),
        n("Cast", [f"{a}sent"], [OUTPUT], name=f"{a}sent_float", to=TensorProto.FLOAT),
    ]
    return nodes, initializers


def _network_nodes(helper, policy: ExportedPolicy, current: str, nodes: list, prefix: str = "") -> str:
    """Append the network's nodes on ``current`` to ``nodes`` (the weights are the initializers
    ``layer{k}.weight``/``.bias``; ``prefix`` names a second pass over them); returns its output."""
    for k, layer in enumerate(policy.layers):
        linear = f"{prefix}layer{k}.linear"
        nodes.append(helper.make_node("Gemm", [current, f"layer{k}.weight", f"layer{k}.bias"], [linear],
                                      name=f"{prefix}layer{k}.gemm", transB=1))
        if layer.activation == "none":
            current = linear
            continue
        op = {"relu": "Relu", "tanh": "Tanh"}[layer.activation]
        current = f"{prefix}layer{k}.{layer.activation}"
        nodes.append(helper.make_node(op, [linear], [current], name=current))
    return current


def _symmetry_nodes(helper, numpy_helper, policy: ExportedPolicy, network_input: str, action: str) -> tuple[list, list, str]:
    """The network's passes on the mirror images of its input and the average of the actions, as
    :class:`~quadrl.controllers.learned.LearnedController` computes them (:mod:`quadrl.policy.symmetry`,
    :func:`~quadrl.policy.symmetry.symmetric_actions`): the half turn ``0.5 * (a + b[:, [2, 3, 0, 1]])``,
    the group of four ``0.25 * ((a + b[:, P_b]) + (c[:, P_c] + d[:, P_d]))``, each mirrored action the
    network's on ``row[:, source] * sign``; returns (nodes, initializers, averaged action)."""
    n = helper.make_node
    nodes, initializers, mirrored = [], [], []
    for j, (name, (source, sign, action_source)) in enumerate(zip(ELEMENTS[policy.symmetry],
                                                                   mirror_tables(policy.symmetry, policy.history,
                                                                                 policy.allocation_input))):
        p = "mirror." if j == 0 else f"mirror.{name}."  # the half turn's names as before the reflections
        initializers += [numpy_helper.from_array(source, f"{p}source"), numpy_helper.from_array(sign, f"{p}sign"),
                         numpy_helper.from_array(action_source, f"{p}action_source")]
        nodes += [n("Gather", [network_input, f"{p}source"], [f"{p}gathered"], name=f"{p}gathered", axis=1),
                  n("Mul", [f"{p}gathered", f"{p}sign"], [f"{p}input"], name=f"{p}input")]
        out = _network_nodes(helper, policy, f"{p}input", nodes, prefix=p)
        nodes.append(n("Gather", [out, f"{p}action_source"], [f"{p}action"], name=f"{p}action", axis=1))
        mirrored.append(f"{p}action")
    nodes.append(n("Add", [action, mirrored[0]], ["mirror.sum"], name="mirror.sum"))
    if len(mirrored) == 1:
        scale, scale_name, total = 0.5, "mirror.half", "mirror.sum"
    else:
        nodes += [n("Add", [mirrored[1], mirrored[2]], ["mirror.reflections"], name="mirror.reflections"),
                  n("Add", ["mirror.sum", "mirror.reflections"], ["mirror.total"], name="mirror.total")]
        scale, scale_name, total = 0.25, "mirror.quarter", "mirror.total"
    initializers.append(numpy_helper.from_array(np.array(scale, np.float32), scale_name))
    nodes.append(n("Mul", [total, scale_name], ["mirror.average"], name="mirror.average"))
    return nodes, initializers, "mirror.average"


def to_onnx(policy: ExportedPolicy) -> bytes:
    """The serialized ONNX model of ``policy`` (the same bytes for the same policy)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, initializers = [], []
    current = INPUT
    if policy.integral:
        nodes, initializers, current = _integral_nodes(helper, numpy_helper, policy.dt_s, policy.integral_settings)
    windowed = policy.history is not None and policy.history > 0
    if policy.history is not None:
        seen = current
        more_nodes, more_initializers, current = _window_nodes(helper, numpy_helper, policy.history, policy.dt_s, seen,
                                                               policy.allocation_input)
        nodes += more_nodes
        initializers += more_initializers
    for k, layer in enumerate(policy.layers):
        initializers += [numpy_helper.from_array(np.ascontiguousarray(layer.weight, np.float32), f"layer{k}.weight"),
                         numpy_helper.from_array(np.ascontiguousarray(layer.bias, np.float32), f"layer{k}.bias")]
    network_input = current
    current = _network_nodes(helper, policy, network_input, nodes)
    if policy.layers[-1].activation != "tanh":
        raise ValueError("the policy's last layer must end in tanh (the deterministic action, SPEC 7)")
    if policy.symmetry is not None:
        more_nodes, more_initializers, current = _symmetry_nodes(helper, numpy_helper, policy, network_input, current)
        nodes += more_nodes
        initializers += more_initializers
    # onnxruntime's Tanh overshoots 1 by up to 2 ulp near |x| = 9; SPEC 9 promises [-1, 1].
    initializers += [numpy_helper.from_array(np.array(-1.0, np.float32), "action.min"),
                     numpy_helper.from_array(np.array(1.0, np.float32), "action.max")]
    allocated = policy.allocation_settings is not None
    command = "network.action" if allocated else OUTPUT  # the network's action, which the window keeps
    nodes.append(helper.make_node("Clip", [current, "action.min", "action.max"], [command], name="action.clip"))
    if windowed:
        more_nodes, more_initializers = _window_out_nodes(helper, numpy_helper, policy.history, seen, command)
        nodes += more_nodes
        initializers += more_initializers
    if allocated:
        more_nodes, more_initializers = _allocation_nodes(helper, numpy_helper, policy.dt_s, policy.allocation_settings, command)
        nodes += more_nodes
        initializers += more_initializers
    inputs = [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["N", OBS_SIZE])]
    outputs = [helper.make_tensor_value_info(OUTPUT, TensorProto.FLOAT, ["N", ACTION_SIZE])]
    doc = f"quadrl {policy.controller} policy: obs [N, 12] -> action [N, 4] (SPEC 3, 9)"
    if policy.integral:
        inputs.append(helper.make_tensor_value_info(STATE_INPUT, TensorProto.DOUBLE, ["N", 3]))
        outputs.append(helper.make_tensor_value_info(STATE_OUTPUT, TensorProto.DOUBLE, ["N", 3]))
        doc = (f"quadrl {policy.controller} policy with its position integral: obs [N, 12] float32 and {STATE_INPUT} "
               f"[N, 3] float64 (the integral I after the previous step; zeros at the start of a flight) -> action "
               f"[N, 4] float32 and {STATE_OUTPUT} [N, 3] float64 (feed it back as {STATE_INPUT} at the next step; one "
               f"step every {policy.dt_s!r} s). Integral: {integral_rule(policy.dt_s, policy.integral_settings)} (SPEC 3, 9)")
    if policy.history is not None:
        size = window_size(policy.history)
        if windowed:
            inputs.append(helper.make_tensor_value_info(WINDOW_INPUT, TensorProto.FLOAT, ["N", size]))
            outputs.append(helper.make_tensor_value_info(WINDOW_OUTPUT, TensorProto.FLOAT, ["N", size]))
            doc += (f". History window: {WINDOW_INPUT} [N, {size}] float32 (zeros at the start of a flight) -> "
                    f"{WINDOW_OUTPUT} (feed it back as {WINDOW_INPUT} at the next step)")
        doc += f". Network input: {window_rule(policy.history, policy.dt_s, policy.allocation_input)}"
    if policy.symmetry is not None:
        doc += f". Action: {symmetry_rule(policy.history, policy.symmetry, policy.allocation_input)}"
    if allocated:
        inputs.append(helper.make_tensor_value_info(ALLOCATION_INPUT, TensorProto.DOUBLE, ["N", STATE_SIZE]))
        outputs.append(helper.make_tensor_value_info(ALLOCATION_OUTPUT, TensorProto.DOUBLE, ["N", STATE_SIZE]))
        doc += (f". Motor allocation: {ALLOCATION_INPUT} [N, {STATE_SIZE}] float64 (ones at the start of a flight) -> "
                f"{ALLOCATION_OUTPUT} (feed it back as {ALLOCATION_INPUT} at the next step); "
                f"{allocation_rule(policy.dt_s, policy.allocation_settings)}")
    graph = helper.make_graph(nodes, f"quadrl_{policy.controller.replace('-', '_')}", inputs, outputs,
                              initializer=initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], ir_version=IR_VERSION,
                              producer_name="quadrl", producer_version=__version__, doc_string=doc)
    props = {PROVENANCE_KEY: policy.provenance_json()}
    rate = repr(1.0 / policy.dt_s)  # after the first piece of state that needs it (the files' order of before)
    if policy.velocity_gains is not None:
        props[GAINS_KEY] = json.dumps(policy.velocity_gains.to_dict(), sort_keys=True)
        props[RATE_KEY] = rate
    if policy.integral:
        props[INTEGRAL_KEY] = json.dumps({**integral_constants(policy.dt_s, policy.integral_settings),
                                          "input": STATE_INPUT, "output": STATE_OUTPUT},
                                         sort_keys=True)
        props[RATE_KEY] = rate
    if policy.history is not None:
        names = {"input": WINDOW_INPUT, "output": WINDOW_OUTPUT} if windowed else {}
        props[WINDOW_KEY] = json.dumps({**window_constants(policy.history, policy.dt_s, policy.allocation_input), **names},
                                       sort_keys=True)
        props[RATE_KEY] = rate
    if policy.symmetry is not None:
        props[SYMMETRY_KEY] = json.dumps(symmetry_constants(policy.symmetry, policy.history, policy.allocation_input),
                                         sort_keys=True)
    if allocated:
        props[ALLOCATION_KEY] = json.dumps({**allocation_constants(policy.dt_s, policy.allocation_settings),
                                            "input": ALLOCATION_INPUT, "output": ALLOCATION_OUTPUT}, sort_keys=True)
        props[RATE_KEY] = rate
    helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    return model.SerializeToString(deterministic=True)


def onnx_metadata(path: str | Path) -> dict[str, str]:
    """The ``metadata_props`` of an ONNX file, as a dict."""
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    return {p.key: p.value for p in model.metadata_props}


def session(path: str | Path, threads: int = 1):
    """An onnxruntime CPU session on ``path`` (one thread by default: a controller runs per step)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])


class OnnxController:
    """A :class:`~quadrl.controllers.base.Controller` that runs an exported ONNX policy, its
    state (the position integral, the adaptive controller's window) fed back from one step to
    the next where the graph carries one; for the cascade, the velocity PID of the file's
    ``quadrl.velocity_gains`` turns its setpoints into motor actions, as
    :class:`~quadrl.controllers.learned.LearnedController` does."""

    def __init__(self, path: str | Path):
        from quadrl.controllers.gains import gains_from_dict
        from quadrl.controllers.pose_pid import VelocityPID

        self.path = Path(path)
        self.session = session(self.path)
        meta = onnx_metadata(self.path)
        provenance = json.loads(meta[PROVENANCE_KEY])
        self.name = f"{provenance['controller']} (onnx)"
        self.pid = None
        if GAINS_KEY in meta:
            self.pid = VelocityPID(gains_from_dict(json.loads(meta[GAINS_KEY]), where=f"{self.path} {GAINS_KEY}"))
        self.carries_integral = INTEGRAL_KEY in meta
        window = json.loads(meta[WINDOW_KEY]) if WINDOW_KEY in meta else None
        self.window_size = window["state_size"] if window is not None else 0
        """Floats of the adaptive window state (0: none)."""
        self.carries_allocation = ALLOCATION_KEY in meta
        """The graph steps a motor allocation (state ``allocation`` [N, 8])."""
        constants = (json.loads(meta[INTEGRAL_KEY]) if self.carries_integral else window if window is not None
                     else json.loads(meta[ALLOCATION_KEY]) if self.carries_allocation else None)
        self.dt_s: float | None = constants["dt_s"] if constants is not None else None
        """The control period the graph's state is stepped with (None: the network alone)."""
        self.integral: np.ndarray | None = None
        """``(N, 3)`` float64: the position integral after the last step (graphs that carry one)."""
        self.window: np.ndarray | None = None
        """``(N, window_size)`` float32: the window after the last step (adaptive graphs)."""
        self.allocation: np.ndarray | None = None
        """``(N, 8)`` float64: the motor allocation's state after the last step (graphs that carry one)."""
        self.n: int | None = None

    def reset(self, n: int, dt: float) -> None:
        if self.dt_s is not None and not math.isclose(dt, self.dt_s, rel_tol=1e-12):
            what = ("steps its position integral" if self.carries_integral else
                    "reads its control period" if self.window_size or not self.carries_allocation else
                    "steps its motor allocation")
            raise ValueError(f"{self.path} {what} at dt = {self.dt_s} s ({1.0 / self.dt_s:g} Hz); "
                             f"got dt = {dt} s (its dt is a constant of the graph: export with --control-hz)")
        self.n = n
        if self.carries_integral:
            self.integral = np.zeros((n, 3))
        if self.window_size:
            self.window = np.zeros((n, self.window_size), np.float32)
        if self.carries_allocation:
            self.allocation = np.ones((n, STATE_SIZE))
        if self.pid is not None:
            self.pid.reset(n, dt)

    def policy(self, obs: np.ndarray) -> np.ndarray:
        """The graph's output for observations ``(N, 12)`` (a stateless graph: the network alone)."""
        if self.carries_integral or self.window_size or self.carries_allocation:
            raise ValueError(f"{self.path} carries state (the position integral, a window or a motor allocation): "
                             "use step(obs, state)")
        return self.session.run([OUTPUT], {INPUT: np.ascontiguousarray(obs, dtype=np.float32)})[0]

    def step(self, obs: np.ndarray, state: np.ndarray | None = None, window: np.ndarray | None = None,
             allocation: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """One step of the graph for observations ``(N, 12)`` and its state after the previous
        step: ``state`` the integral ``(N, 3)`` float64 (graphs with one), ``window`` ``(N,
        window_size)`` float32 (adaptive graphs), ``allocation`` ``(N, 8)`` float64 (graphs with a
        motor allocation). Returns the action, then ``state_out``, ``window_out`` and
        ``allocation_out`` in that order, those the graph carries."""
        feed = {INPUT: np.ascontiguousarray(obs, dtype=np.float32)}
        outputs = [OUTPUT]
        if self.carries_integral:
            feed[STATE_INPUT] = np.ascontiguousarray(state, dtype=np.float64)
            outputs.append(STATE_OUTPUT)
        if self.window_size:
            feed[WINDOW_INPUT] = np.ascontiguousarray(window, dtype=np.float32)
            outputs.append(WINDOW_OUTPUT)
        if self.carries_allocation:
            feed[ALLOCATION_INPUT] = np.ascontiguousarray(allocation, dtype=np.float64)
            outputs.append(ALLOCATION_OUTPUT)
        return tuple(self.session.run(outputs, feed))

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        from quadrl.controllers.velocity_commands import velocity_setpoints

        obs = check_observations(obs, self.n, self.name)
        if self.carries_integral or self.window_size or self.carries_allocation:
            out = list(self.step(obs, self.integral, self.window, self.allocation))
            action = out.pop(0)
            if self.carries_integral:
                self.integral = out.pop(0)
            if self.window_size:
                self.window = out.pop(0)
            if self.carries_allocation:
                self.allocation = out.pop(0)
        else:
            action = self.policy(obs)
        if self.pid is None:
            return action
        velocity, yaw_rate = velocity_setpoints(action)
        return self.pid.track(obs, velocity, yaw_rate, targets)

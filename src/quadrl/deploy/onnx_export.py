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
from quadrl.deploy.policy import ACTION_SIZE, CONTROL_DT_S, OBS_SIZE, ExportedPolicy, integral_constants, integral_rule
from quadrl.policy.integral import (POSITION_INTEGRAL_GAIN, POSITION_INTEGRAL_LIMIT_M,
                                                  POSITION_INTEGRAL_RADIUS_M)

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


def _integral_nodes(helper, numpy_helper) -> tuple[list, list, str]:
    """Nodes and initializers that step the position integral (``STATE_INPUT`` -> ``STATE_OUTPUT``)
    and build the network's input, ``obs`` with ``e`` replaced by ``float32(e + I')``; returns
    (nodes, initializers, input name). The double arithmetic is numpy's (PositionIntegral.shift):
    ``|e| = sqrt((x*x + y*y) + z*z)``, the step ``e * (K * dt)`` added where ``|e| <= R`` (0.0
    elsewhere), then clipped."""
    from onnx import TensorProto

    def const(name, value, dtype=np.float64):
        return numpy_helper.from_array(np.array(value, dtype), name)

    initializers = [
        const("integral.axes", [1], np.int64), const("integral.e_starts", [0], np.int64),
        const("integral.e_ends", [3], np.int64), const("integral.rest_starts", [3], np.int64),
        const("integral.rest_ends", [OBS_SIZE], np.int64), const("integral.split", [1, 1, 1], np.int64),
        const("integral.radius_m", POSITION_INTEGRAL_RADIUS_M),
        const("integral.gain_dt", POSITION_INTEGRAL_GAIN * CONTROL_DT_S),
        const("integral.zero", 0.0), const("integral.min", -POSITION_INTEGRAL_LIMIT_M),
        const("integral.max", POSITION_INTEGRAL_LIMIT_M),
    ]
    n = helper.make_node
    nodes = [
        n("Slice", [INPUT, "integral.e_starts", "integral.e_ends", "integral.axes"], ["integral.e32"], name="integral.e_slice"),
        n("Cast", ["integral.e32"], ["integral.e"], name="integral.e_double", to=TensorProto.DOUBLE),
        n("Split", ["integral.e", "integral.split"], ["integral.ex", "integral.ey", "integral.ez"], name="integral.e_split", axis=1),
        n("Mul", ["integral.ex", "integral.ex"], ["integral.xx"], name="integral.xx"),
        n("Mul", ["integral.ey", "integral.ey"], ["integral.yy"], name="integral.yy"),
        n("Mul", ["integral.ez", "integral.ez"], ["integral.zz"], name="integral.zz"),
        n("Add", ["integral.xx", "integral.yy"], ["integral.xy"], name="integral.xy"),
        n("Add", ["integral.xy", "integral.zz"], ["integral.norm2"], name="integral.norm2"),
        n("Sqrt", ["integral.norm2"], ["integral.norm"], name="integral.norm"),
        n("LessOrEqual", ["integral.norm", "integral.radius_m"], ["integral.inside"], name="integral.inside"),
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


def to_onnx(policy: ExportedPolicy) -> bytes:
    """The serialized ONNX model of ``policy`` (the same bytes for the same policy)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, initializers = [], []
    current = INPUT
    if policy.integral:
        nodes, initializers, current = _integral_nodes(helper, numpy_helper)
    for k, layer in enumerate(policy.layers):
        w, b = f"layer{k}.weight", f"layer{k}.bias"
        initializers += [numpy_helper.from_array(np.ascontiguousarray(layer.weight, np.float32), w),
                         numpy_helper.from_array(np.ascontiguousarray(layer.bias, np.float32), b)]
        linear = f"layer{k}.linear"
        nodes.append(helper.make_node("Gemm", [current, w, b], [linear], name=f"layer{k}.gemm", transB=1))
        if layer.activation == "none":
            current = linear
            continue
        op = {"relu": "Relu", "tanh": "Tanh"}[layer.activation]
        current = f"layer{k}.{layer.activation}"
        nodes.append(helper.make_node(op, [linear], [current], name=current))
    if policy.layers[-1].activation != "tanh":
        raise ValueError("the policy's last layer must end in tanh (the deterministic action, SPEC 7)")
    # onnxruntime's Tanh overshoots 1 by up to 2 ulp near |x| = 9; SPEC 9 promises [-1, 1].
    initializers += [numpy_helper.from_array(np.array(-1.0, np.float32), "action.min"),
                     numpy_helper.from_array(np.array(1.0, np.float32), "action.max")]
    nodes.append(helper.make_node("Clip", [current, "action.min", "action.max"], [OUTPUT], name="action.clip"))
    inputs = [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["N", OBS_SIZE])]
    outputs = [helper.make_tensor_value_info(OUTPUT, TensorProto.FLOAT, ["N", ACTION_SIZE])]
    doc = f"quadrl {policy.controller} policy: obs [N, 12] -> action [N, 4] (SPEC 3, 9)"
    if policy.integral:
        inputs.append(helper.make_tensor_value_info(STATE_INPUT, TensorProto.DOUBLE, ["N", 3]))
        outputs.append(helper.make_tensor_value_info(STATE_OUTPUT, TensorProto.DOUBLE, ["N", 3]))
        doc = (f"quadrl {policy.controller} policy with its position integral: obs [N, 12] float32 and {STATE_INPUT} "
               f"[N, 3] float64 (the integral I after the previous step; zeros at the start of a flight) -> action "
               f"[N, 4] float32 and {STATE_OUTPUT} [N, 3] float64 (feed it back as {STATE_INPUT} at the next step; one "
               f"step every {CONTROL_DT_S!r} s). Integral: {integral_rule()} (SPEC 3, 9)")
    graph = helper.make_graph(nodes, f"quadrl_{policy.controller.replace('-', '_')}", inputs, outputs,
                              initializer=initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], ir_version=IR_VERSION,
                              producer_name="quadrl", producer_version=__version__, doc_string=doc)
    props = {PROVENANCE_KEY: policy.provenance_json()}
    if policy.velocity_gains is not None:
        props[GAINS_KEY] = json.dumps(policy.velocity_gains.to_dict(), sort_keys=True)
        props[RATE_KEY] = repr(float(policy.provenance["control_rate_hz"]))
    if policy.integral:
        props[INTEGRAL_KEY] = json.dumps({**integral_constants(), "input": STATE_INPUT, "output": STATE_OUTPUT},
                                         sort_keys=True)
        props[RATE_KEY] = repr(1.0 / CONTROL_DT_S)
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
    position integral fed back from one step to the next where the graph carries one; for the
    cascade, the velocity PID of the file's ``quadrl.velocity_gains`` turns its setpoints into
    motor actions, as :class:`~quadrl.controllers.learned.LearnedController` does."""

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
        self.dt_s: float | None = json.loads(meta[INTEGRAL_KEY])["dt_s"] if INTEGRAL_KEY in meta else None
        """The control period the graph's position integral is stepped with (None: the network alone)."""
        self.integral: np.ndarray | None = None
        """``(N, 3)`` float64: the position integral after the last step (graphs that carry one)."""
        self.n: int | None = None

    def reset(self, n: int, dt: float) -> None:
        if self.dt_s is not None and not math.isclose(dt, self.dt_s, rel_tol=1e-12):
            raise ValueError(f"{self.path} steps its position integral at dt = {self.dt_s} s ({1.0 / self.dt_s:g} Hz); "
                             f"got dt = {dt} s (its dt is a constant of the graph)")
        self.n = n
        if self.dt_s is not None:
            self.integral = np.zeros((n, 3))
        if self.pid is not None:
            self.pid.reset(n, dt)

    def policy(self, obs: np.ndarray) -> np.ndarray:
        """The graph's output for observations ``(N, 12)`` (a stateless graph: the network alone)."""
        if self.dt_s is not None:
            raise ValueError(f"{self.path} carries the position integral as its state: use step(obs, state)")
        return self.session.run([OUTPUT], {INPUT: np.ascontiguousarray(obs, dtype=np.float32)})[0]

    def step(self, obs: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(action, state_out)`` of a graph with the position integral, for observations
        ``(N, 12)`` and the integral after the previous step ``(N, 3)``."""
        feed = {INPUT: np.ascontiguousarray(obs, dtype=np.float32),
                STATE_INPUT: np.ascontiguousarray(state, dtype=np.float64)}
        action, state_out = self.session.run([OUTPUT, STATE_OUTPUT], feed)
        return action, state_out

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        from quadrl.controllers.velocity_commands import velocity_setpoints

        obs = check_observations(obs, self.n, self.name)
        if self.integral is not None:
            action, self.integral = self.step(obs, self.integral)
        else:
            action = self.policy(obs)
        if self.pid is None:
            return action
        velocity, yaw_rate = velocity_setpoints(action)
        return self.pid.track(obs, velocity, yaw_rate, targets)

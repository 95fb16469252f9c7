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

A stateful policy would add an input ``state`` ``[N, S]`` and an output ``state_out`` ``[N, S]``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from quadrl import __version__
from quadrl.controllers.base import Targets, check_observations
from quadrl.deploy.policy import ACTION_SIZE, OBS_SIZE, ExportedPolicy

OPSET = 17
"""ONNX operator set [chosen: Gemm-13, Relu-14, Tanh-13 and Clip-13 are all in it; onnxruntime >= 1.13 runs it]."""
IR_VERSION = 8
"""ONNX IR version matching :data:`OPSET` (so older runtimes load the file too)."""
INPUT, OUTPUT = "obs", "action"
PROVENANCE_KEY = "quadrl.provenance"
GAINS_KEY = "quadrl.velocity_gains"
RATE_KEY = "quadrl.control_rate_hz"


def to_onnx(policy: ExportedPolicy) -> bytes:
    """The serialized ONNX model of ``policy`` (the same bytes for the same policy)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, initializers = [], []
    current = INPUT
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
    graph = helper.make_graph(
        nodes, f"quadrl_{policy.controller.replace('-', '_')}",
        [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["N", OBS_SIZE])],
        [helper.make_tensor_value_info(OUTPUT, TensorProto.FLOAT, ["N", ACTION_SIZE])],
        initializer=initializers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], ir_version=IR_VERSION,
                              producer_name="quadrl", producer_version=__version__,
                              doc_string=f"quadrl {policy.controller} policy: obs [N, 12] -> action [N, 4] (SPEC 3, 9)")
    props = {PROVENANCE_KEY: policy.provenance_json()}
    if policy.velocity_gains is not None:
        props[GAINS_KEY] = json.dumps(policy.velocity_gains.to_dict(), sort_keys=True)
        props[RATE_KEY] = repr(float(policy.provenance["control_rate_hz"]))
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
    """A :class:`~quadrl.controllers.base.Controller` that runs an exported ONNX policy; for the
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
        self.n: int | None = None

    def reset(self, n: int, dt: float) -> None:
        self.n = n
        if self.pid is not None:
            self.pid.reset(n, dt)

    def policy(self, obs: np.ndarray) -> np.ndarray:
        """The graph's output for observations ``(N, 12)``."""
        return self.session.run([OUTPUT], {INPUT: np.ascontiguousarray(obs, dtype=np.float32)})[0]

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        from quadrl.controllers.velocity_commands import velocity_setpoints

        obs = check_observations(obs, self.n, self.name)
        action = self.policy(obs)
        if self.pid is None:
            return action
        velocity, yaw_rate = velocity_setpoints(action)
        return self.pid.track(obs, velocity, yaw_rate, targets)

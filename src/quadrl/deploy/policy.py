"""What an exporter writes, read once from a policy file: the deterministic network as plain
float32 arrays, the cascade's velocity PID gains, whether the position integral flies with it, and
the provenance every exported file carries.

The network of a SAC actor [SPEC 7] at deployment is ``tanh(mean(body(obs)))``: the ReLU body
and the linear mean head; the ``log_sigma`` head only shapes exploration and is left out. Each
layer is a :class:`Dense` (``y = act(W x + b)``). A stateful policy (an adaptive controller with
a history or a recurrent state) would add its own layer kind whose state is an explicit input
and output of the exported function (ONNX ``state`` in, ``state_out`` out; in C a member of
``quadrl_policy_state``); the exporters only ever see this description, never the torch module.

The position integral. A learned controller flies by default with the integral of its position
error outside the network (:class:`quadrl.policy.integral.PositionIntegral`, used by
:class:`quadrl.controllers.learned.LearnedController`): the network reads the observation with its
position error ``e`` replaced by ``e + I``. Its exports carry it (``integral=True``, the default of
:func:`read_policy`) as the one piece of state they keep beside the cascade's PID: C a member of
``quadrl_policy_state``, ONNX an explicit float64 ``state`` input and ``state_out`` output; the
rule and constants they print come from :func:`integral_rule` and :func:`integral_constants`, that
is from the Python constants. ``integral=False`` exports the network alone (``LearnedController(...,
integral=False)``, the paper's controller): the files are those of before the integral existed.

The symmetries. A policy file may ask for its network to be averaged with its mirror images
(``symmetry``, :mod:`quadrl.policy.symmetry`); :attr:`ExportedPolicy.symmetry` says so, and the
exporters then run the network two or four times from :func:`~quadrl.policy.symmetry.mirror_tables`'
tables, the ones the Python controller reads (:func:`symmetry_constants` records them in the provenance).

The motor allocation. A policy file may ask for the network's motor commands to be re-scaled by
in-flight estimates of the motors' efficiencies (``motor_allocation``, :mod:`quadrl.policy.allocation`);
:attr:`ExportedPolicy.allocation_settings` says so, and the exports then carry its eight doubles per
vehicle as a further state (ONNX ``allocation`` in, ``allocation_out`` out; C members of
``quadrl_policy_state``), stepped by :func:`allocation_rule`, the Python operations in their order,
so the state is the Python one bit for bit given the same commands. ``allocation=False`` exports the
commands as the network gives them (``LearnedController(..., allocation=False)``). A policy trained
with ``allocation_input`` also reads the allocation's estimated deficits ``float32(1 - e)``, the
window row's last four entries (:attr:`ExportedPolicy.allocation_input`), from the allocation state
the export carries, before this step's update, as the Python controller reads them; such a file
cannot be exported without its allocation.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quadrl import __version__
from quadrl.controllers.gains import PIDGains
from quadrl.deploy.formats import EXPORTABLE
from quadrl.io import file_sha256
from quadrl.policy.allocation import COMMAND_EPS, STATE_SIZE, AllocationSettings
from quadrl.policy.history import ACT_WIDTH, OBS_WIDTH, PERIOD_SCALE_S, input_width, period_entry
from quadrl.policy.integral import DEFAULT_INTEGRAL, IntegralSettings
from quadrl.policy.symmetry import ACTION_SOURCE, ELEMENTS, HALF_TURN, mirror_table, mirror_tables

OBS_SIZE = 12  # [SPEC 3]
CONTROL_DT_S = 1.0 / 40.0
"""Control period of an export's state: the cascade's velocity PID and the position integral are
stepped with it [SPEC 5: 40 Hz, the rate the policies are flown at]."""
ACTION_SIZE = 4  # [SPEC 3]

ACTION_MEANING = {
    "adaptive": "normalized motor speeds a_i in [-1, 1], Omega_i = 5323 (1 + a_i) RPM, motors 1..4 (SPEC 1, 3)",
    "fully-learned": "normalized motor speeds a_i in [-1, 1], Omega_i = 5323 (1 + a_i) RPM, motors 1..4 (SPEC 1, 3)",
    "fixed": "normalized motor speeds a_i in [-1, 1], Omega_i = 5323 (1 + a_i) RPM, motors 1..4 (SPEC 1, 3)",
    "cascade": "world-frame velocity setpoints v_x, v_y, v_z (x 1 m/s) and yaw-rate setpoint (x 1 rad/s), "
               "each in [-1, 1], for the velocity PID whose gains are in velocity_gains (SPEC 3, 5)",
}
OBSERVATION_MEANING = (
    "[e_x, e_y, e_z, e_psi, phi, theta, u, v, w, p, q, r]: e = position - target on world axes (m, z up, "
    "clipped to length 1 m), e_psi = wrap(psi - psi_target) to [-pi, pi) (rad), roll and pitch (rad, ZYX Euler), "
    "body-frame velocity (m/s, x forward, y left, z up), body rates (rad/s) (SPEC 3)"
)


def integral_rule(dt_s: float = CONTROL_DT_S, settings: IntegralSettings = DEFAULT_INTEGRAL) -> str:
    """The position integral as the exports compute it, in words, with its constants (those of
    :mod:`quadrl.policy.integral` unless the policy records others; as
    :class:`~quadrl.policy.integral.PositionIntegral`)."""
    speed = settings.speed_m_s is not None
    return ("I = (0, 0, 0) (m, world axes) at the start of every flight; at every control step, before the "
            "network reads the observation: e = obs[0:3] (the position error as given, after its 1 m clip), "
            + ("u = obs[6:9] (the body velocity), " if speed else "")
            + f"in float64; if |e| <= R{' and |u| <= S' if speed else ''}: I <- I + e * (K * dt); then each entry "
            "I <- clip(I, -L, L); the network "
            f"reads obs with obs[0:3] replaced by float32(e + I) (the cascade's velocity PID reads the unshifted "
            f"obs). K = {settings.gain_per_s!r} 1/s, R = {settings.radius_m!r} m, "
            f"L = {settings.limit_m!r} m, " + (f"S = {settings.speed_m_s!r} m/s, " if speed else "")
            + f"dt = the control period ({dt_s!r} s), |e| = sqrt((e_x^2 + e_y^2) "
            f"+ e_z^2){' and |u| alike' if speed else ''} (quadrl.policy.integral.PositionIntegral)")


def integral_constants(dt_s: float = CONTROL_DT_S, settings: IntegralSettings = DEFAULT_INTEGRAL) -> dict:
    """The position integral's constants and rule, as the exports' metadata records them."""
    speed = {} if settings.speed_m_s is None else {"speed_m_s": settings.speed_m_s}
    return {"enabled": True, "gain_per_s": settings.gain_per_s, "radius_m": settings.radius_m,
            "limit_m": settings.limit_m, **speed, "dt_s": dt_s, "precision": "float64",
            "rule": integral_rule(dt_s, settings)}


def allocation_rule(dt_s: float, settings: AllocationSettings) -> str:
    """The motor allocation as the exports compute it, in words, with its constants (as
    :class:`~quadrl.policy.allocation.MotorAllocation`)."""
    return ("after the network (and the window's update, which keeps the network's action a): e = (1, 1, 1, 1) and "
            "m = (1, 1, 1, 1) at the start of every flight; at every control step, in float64, a = clip(a, -1, 1), "
            "m <- m + min(1, dt / T) * ((1 + a)^2 - m), h = m + eps, h_mean = ((h_1 + h_2) + (h_3 + h_4)) * 0.25; "
            "if (p^2 + q^2) + r^2 <= G * G (obs[9:12]): e <- e * max(1 - (K * dt) * (h / h_mean - 1), 0); then "
            "e <- max(e / max(e), F); the motors are sent float32(clip((1 + a) / sqrt(e) - 1, -1, 1)). "
            f"K = {settings.gain_per_s!r} 1/s, T = {settings.average_s!r} s, G = {settings.rate_gate!r} rad/s, "
            f"F = {settings.floor!r}, eps = {COMMAND_EPS!r}, dt = the control period ({dt_s!r} s) "
            "(quadrl.policy.allocation.MotorAllocation)" + _allocation_options(settings))


def _allocation_options(settings: AllocationSettings) -> str:
    """The options of the allocation's rule that are on, in words (empty for the rule without options, round 20's)."""
    words = ""
    if settings.yaw_free:
        words += ("; yaw_free: before e moves, x = h / h_mean - 1 <- x - ((x_1 - x_2) + (x_3 - x_4)) * 0.25 * "
                  "(1, -1, 1, -1), and e <- e * max(1 - (K * dt) * x, 0)")
    if settings.band:
        words += (f"; band B = {settings.band!r}: the motors are sent clip((1 + a) / sqrt(1 - max(0, (1 - e) - B) / "
                  "(1 - B)) - 1, -1, 1)")
    return words


def allocation_constants(dt_s: float, settings: AllocationSettings) -> dict:
    """The motor allocation's constants, state layout and rule, as the exports' metadata records them."""
    return {"enabled": True, **settings.to_dict(), "command_eps": COMMAND_EPS, "dt_s": dt_s, "precision": "float64",
            "state_size": STATE_SIZE, "state": "e_1 .. e_4 (the efficiency estimates), m_1 .. m_4 (the averaged "
            "squared commands)", "initial": 1.0, "rule": allocation_rule(dt_s, settings)}


def window_size(history: int) -> int:
    """Floats of the window state the exports carry for ``history`` steps: ``K`` observations,
    ``K`` actions and the "started" flag (0 for ``K = 0``: the input is then the observation and
    the period, no state)."""
    return history * (OBS_WIDTH + ACT_WIDTH) + 1 if history > 0 else 0


def window_rule(history: int, dt_s: float = CONTROL_DT_S, deficits: bool = False) -> str:
    """The adaptive network's input and its window state, in words (as
    :class:`~quadrl.policy.history.HistoryWindow` and :class:`~quadrl.policy.inputs.ActorInputs`);
    ``deficits``: the row ends with the motor allocation's estimated deficits (``allocation_input``)."""
    k, width = history, input_width(history, deficits)
    seen = "o = the observation as the network reads it (obs, with obs[0:3] shifted by the position integral where the export carries it)"
    period = (f"the {'period' if deficits else 'last'} entry is float32(dt / {PERIOD_SCALE_S!r} s) = {float(period_entry(dt_s))!r} (dt = {dt_s!r} s, "
              f"the control period)")
    then = ", then the period, then d (4)" if deficits else ", then the period"
    deficit = ("; d = float32(1 - e), e the motor allocation's efficiency estimates as its state holds them before "
               "this step's update (0: healthy)") if deficits else ""
    if k == 0:
        return f"the network reads {width} values: {seen}{then}; {period}{deficit}; no window (K = 0)"
    return (f"the network reads {width} values: o_t (12), o_(t-1) .. o_(t-{k}) (12 each, newest first), a_(t-1) .. "
            f"a_(t-{k}) (4 each, newest first){then}; {seen}; a = the action it gave, clipped to [-1, 1]; "
            f"at the first step of a flight the window holds o_t {k} times and actions 0; after each step o_t and a_t "
            f"enter the window at the front and the oldest leave; {period}{deficit}")


def window_constants(history: int, dt_s: float = CONTROL_DT_S, deficits: bool = False) -> dict:
    """The window's layout and rule, as the exports' metadata records them (``allocation_input``
    only where the row ends with the allocation's deficits, so that other exports' metadata stays as it was)."""
    return {"history": history, "input_size": input_width(history, deficits), "state_size": window_size(history),
            "period": float(period_entry(dt_s)), "period_scale_s": PERIOD_SCALE_S, "dt_s": dt_s,
            **({"allocation_input": True} if deficits else {}), "rule": window_rule(history, dt_s, deficits)}


def symmetry_rule(history: int | None, symmetry: str = HALF_TURN, deficits: bool = False) -> str:
    """The averaged action in words, for the exports' doc strings and headers (``deficits``: the
    row ends with the allocation's deficits, relabelled as the motors)."""
    row = "the 12 values" if history is None else "the window's row"
    relabelled = ", and the deficits' motors alike" if deficits else ""
    motors = ", ".join(str(int(k)) for k in ACTION_SOURCE)
    if symmetry == HALF_TURN:
        return ("the network's action averaged with its mirror image under the half turn (quadrl.policy.symmetry): "
                f"0.5 * (a + b[{motors}]), b the network's action on {row} mirrored as in[source[k]] * sign[k], "
                f"the observation (e_x, e_y, phi, theta, u, v, p, q) negated and the past actions' motors 1 <-> 3, 2 <-> 4{relabelled}")
    tables = mirror_tables(symmetry, history, deficits)
    terms = ", ".join(f"{name} {chr(ord('b') + j)}[{', '.join(str(int(k)) for k in t[2])}]"
                      for j, (name, t) in enumerate(zip(ELEMENTS[symmetry], tables)))
    return ("the network's action averaged with its mirror images under the half turn and the reflections in the "
            f"diagonals x = y and x = -y (quadrl.policy.symmetry): 0.25 * ((a + b[P_b]) + (c[P_c] + d[P_d])), a the "
            f"network's action on {row}, b, c, d on {row} mirrored as in[source[k]] * sign[k] by each map's table "
            f"(the metadata's elements), the motors relabelled{relabelled}: {terms}")


def symmetry_constants(symmetry: str, history: int | None, deficits: bool = False) -> dict:
    """The mirror's tables, as the exports' metadata records them: the half turn's at the top level
    (``source``, ``sign``, ``action_source``), every map's in ``elements``."""
    source, sign = mirror_table(history, deficits=deficits)
    elements = [{"map": name, "source": t[0].tolist(), "sign": t[1].tolist(), "action_source": t[2].tolist()}
                for name, t in zip(ELEMENTS[symmetry], mirror_tables(symmetry, history, deficits))]
    return {"symmetry": symmetry, "source": source.tolist(), "sign": sign.tolist(),
            "action_source": ACTION_SOURCE.tolist(), "elements": elements,
            "rule": symmetry_rule(history, symmetry, deficits)}


@dataclass(frozen=True)
class Dense:
    """``y = activation(weight @ x + bias)``; ``weight`` float32 ``(out, in)``."""

    weight: np.ndarray
    bias: np.ndarray
    activation: str
    """``relu``, ``tanh`` or ``none``."""


@dataclass(frozen=True)
class ExportedPolicy:
    """A policy as the exporters see it."""

    controller: str
    layers: tuple[Dense, ...]
    """Input (:attr:`input_size`) -> action (4), in order; the last ends in ``tanh``."""
    velocity_gains: PIDGains | None
    """The cascade's velocity PID (the gains the policy was trained with); None otherwise."""
    provenance: dict
    """Controller, policy file and its sha256, the policy file's metadata, quadrl version, commit."""
    integral: bool = False
    """The export flies the position integral (see the module doc); :func:`read_policy` sets it
    (True by default, as ``LearnedController``); a bare description is the network alone."""
    history: int | None = None
    """The adaptive controller's window (control steps, :mod:`quadrl.policy.history`); None: the
    network reads the 12 values alone (the paper's controllers)."""
    dt_s: float = CONTROL_DT_S
    """The control period the export's state is stepped with (the integral, the cascade's PID,
    the window's period entry) [SPEC 5: 40 Hz by default]."""
    integral_settings: IntegralSettings = DEFAULT_INTEGRAL
    """The integral's K, R, L: the policy file's, else the module's."""
    symmetry: str | None = None
    """``"half-turn"`` or ``"half-turn+diagonals"``: the action is the network's averaged with its
    mirror images (:mod:`quadrl.policy.symmetry`), as the policy file asks; None: the network's."""
    allocation_settings: AllocationSettings | None = None
    """The motor allocation's K, T, G, F (:mod:`quadrl.policy.allocation`) where the policy file asks
    for one and the export carries it; None: the network's commands are sent as they are."""
    allocation_input: bool = False
    """The network also reads the allocation's estimated deficits, the window row's last four
    entries (a policy trained with ``allocation_input``; then :attr:`allocation_settings` is set)."""

    def __post_init__(self):
        if self.allocation_input and (self.allocation_settings is None or self.history is None):
            raise ValueError("an export whose network reads the allocation's deficits (allocation_input) needs its "
                             "window (history) and its motor allocation (allocation_settings)")

    @property
    def input_size(self) -> int:
        """Width of the network's input: 12, or the adaptive window's row."""
        return OBS_SIZE if self.history is None else input_width(self.history, self.allocation_input)

    def provenance_json(self) -> str:
        """The provenance as canonical JSON (sorted keys), the same bytes for the same input."""
        return json.dumps(self.provenance, sort_keys=True, default=_plain, allow_nan=False)


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (tuple, set)):
        return list(value)
    return str(value)


def _finite_json(value):
    """JSON has no NaN: non-finite floats become null (as :func:`quadrl.io.write_json` does)."""
    if isinstance(value, dict):
        return {str(k): _finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def layers_of(actor, input_size: int = OBS_SIZE) -> tuple[Dense, ...]:
    """The deterministic network of a :class:`quadrl.policy.actor.Actor` as :class:`Dense` layers:
    its body (Linear, ReLU, ...) then the mean head with ``tanh``; ``input_size``: 12, or the
    adaptive controller's window row (:func:`quadrl.policy.history.input_width`)."""
    from torch import nn

    layers: list[Dense] = []
    for module in actor.body:
        if isinstance(module, nn.Linear):
            w = module.weight.detach().cpu().numpy().astype(np.float32)
            b = module.bias.detach().cpu().numpy().astype(np.float32)
            layers.append(Dense(w, b, "none"))
        elif isinstance(module, nn.ReLU) and layers and layers[-1].activation == "none":
            last = layers[-1]
            layers[-1] = Dense(last.weight, last.bias, "relu")
        else:
            raise ValueError(f"the actor's body holds a {type(module).__name__} where Linear and ReLU alternate; "
                             "the exporters know only SPEC 7's MLP")
    head = actor.mean
    layers.append(Dense(head.weight.detach().cpu().numpy().astype(np.float32),
                        head.bias.detach().cpu().numpy().astype(np.float32), "tanh"))
    width = input_size
    for k, layer in enumerate(layers):
        if layer.weight.shape[1] != width or layer.bias.shape != (layer.weight.shape[0],):
            raise ValueError(f"layer {k} has weight {layer.weight.shape} and bias {layer.bias.shape} after a width of {width}")
        if not (np.all(np.isfinite(layer.weight)) and np.all(np.isfinite(layer.bias))):
            raise ValueError(f"layer {k} of the policy has non-finite weights; it cannot be exported")
        width = layer.weight.shape[0]
    if width != ACTION_SIZE:
        raise ValueError(f"the policy outputs {width} values; an exported policy outputs {ACTION_SIZE} (SPEC 9)")
    return tuple(layers)


def load_learned(controller: str, policy: str | Path | None = None, integral: bool = True, symmetry: bool = True,
                 allocation: bool = True):
    """``(LearnedController, path)`` for ``policy`` (default: the shipped policy of
    ``controller``): what ``quadrl.controllers.load(controller, policy=..., integral=...)`` flies.

    ``ValueError`` (one line) for an unknown controller, a missing, empty or unreadable file, and
    a policy trained for another controller."""
    if controller not in EXPORTABLE:
        raise ValueError(f"controller {controller!r} cannot be exported; choose one of {list(EXPORTABLE)}")
    from quadrl.controllers.learned import LearnedController, shipped_policy_path

    path = Path(policy) if policy is not None else shipped_policy_path(controller)
    if not path.is_file():
        raise ValueError(f"policy file {path} does not exist" + ("" if path.exists() else
                         "; train one with `quadrl train --controller ...`"))
    if path.stat().st_size == 0:
        raise ValueError(f"policy file {path} is empty")
    try:
        learned = LearnedController(controller, path, integral=integral, symmetry=symmetry, allocation=allocation)
    except ValueError:
        raise
    except Exception as err:  # a file no loader can read: one line, not a traceback
        raise ValueError(f"policy file {path} could not be read as a policy ({type(err).__name__}: {err})") from None
    trained_for = learned.metadata.get("controller")
    if trained_for is not None and trained_for != controller:
        raise ValueError(f"policy file {path} holds a {trained_for!r} policy, not a {controller!r} one; "
                         f"use --controller {trained_for} or another --policy")
    return learned, path


def control_period(control_hz: float | None) -> float:
    """The export's control period (s) for a rate in Hz (None: the experiments' 40 Hz), or one line
    naming the allowed range (``quadrl.envs.core.CONTROL_HZ_RANGE``)."""
    if control_hz is None:
        return CONTROL_DT_S
    from quadrl.envs.core import CONTROL_HZ_RANGE

    lo, hi = CONTROL_HZ_RANGE
    if (isinstance(control_hz, (bool, np.bool_)) or not isinstance(control_hz, (int, float, np.integer, np.floating))
            or not math.isfinite(control_hz) or not lo <= control_hz <= hi):
        raise ValueError(f"control_hz = {control_hz!r} must be a control rate in [{lo:g}, {hi:g}] Hz")
    return 1.0 / float(control_hz)


def read_policy(controller: str, policy: str | Path | None = None, integral: bool = True,
                control_hz: float | None = None, symmetry: bool = True, allocation: bool = True) -> ExportedPolicy:
    """The :class:`ExportedPolicy` of ``policy`` (default: the shipped policy of ``controller``),
    read through the controller that flies it (:func:`load_learned`, with its errors);
    ``integral``: with the position integral (the default, as ``LearnedController``) or the
    network alone; ``control_hz``: the rate its state is stepped at (default 40 Hz). The
    provenance of an integral export says so (``position_integral``: its constants and rule); that
    of a network-only one is as it was before the integral existed; an adaptive one records its
    window (``history_window``: :func:`window_constants`); ``symmetry``: the mirror average the file
    asks for (default) or the network as trained; ``allocation``: the motor allocation the file asks
    for (default; ``motor_allocation``: :func:`allocation_constants`) or the commands as they are."""
    from quadrl.io import git_commit

    dt_s = control_period(control_hz)
    learned, path = load_learned(controller, policy, integral, symmetry, allocation)
    if learned.allocation_settings is not None and learned.pid is not None:
        raise ValueError(f"policy file {path} asks a cascade for a motor allocation (motor_allocation), which the "
                         "exports do not carry beside the velocity PID; export it with --no-allocation")
    metadata = {k: v for k, v in learned.metadata.items() if k != "actor"}
    gains = learned.pid.gains if learned.pid is not None else None
    provenance = {
        "controller": controller,
        "policy_file": path.name,
        "policy_sha256": file_sha256(path),
        "policy_metadata": _finite_json(json.loads(json.dumps(metadata, default=_plain))),
        "quadrl_version": __version__,
        "commit": git_commit(),
        "observation": OBSERVATION_MEANING,
        "action": ACTION_MEANING[controller],
    }
    allocated = learned.allocation_settings
    stepped = gains is not None or learned.use_integral or learned.history is not None or allocated is not None
    if gains is not None:
        provenance["velocity_gains"] = gains.to_dict()
    if learned.use_integral:
        provenance["position_integral"] = integral_constants(dt_s, learned.integral_settings)
    deficits = learned.allocation_input  # the controller refuses such a file without its allocation
    if learned.history is not None:
        provenance["history_window"] = window_constants(learned.history, dt_s, deficits)
    if learned.symmetry is not None:
        provenance["symmetry"] = symmetry_constants(learned.symmetry, learned.history, deficits)
    if allocated is not None:
        provenance["motor_allocation"] = allocation_constants(dt_s, allocated)
    if stepped:
        provenance["control_rate_hz"] = 1.0 / dt_s  # [SPEC 5: 40 Hz by default]
    elif control_hz is not None:
        raise ValueError(f"control_hz = {control_hz!r}: the network alone of {controller!r} keeps no state and has no "
                         "control period; leave control_hz out")
    width = OBS_SIZE if learned.history is None else input_width(learned.history, deficits)
    return ExportedPolicy(controller, layers_of(learned.actor, width), gains, provenance, learned.use_integral,
                          learned.history, dt_s, learned.integral_settings, learned.symmetry, allocated, deficits)

"""A policy as a dependency-free C99 ``.h``/``.c`` pair, and a controller that flies the compiled code.

The generated code allocates nothing and includes only ``<math.h>`` (link with ``-lm``):

.. code-block:: c

    quadrl_policy_state s;
    float obs[12], action[4];
    quadrl_policy_reset(&s);                  /* at the start of every flight */
    quadrl_policy_act(&s, obs, action);       /* once per control step */

- ``quadrl_policy_network(obs, out)``: the policy network alone, ``tanh(mean)`` [SPEC 7].
- Weights are ``static const float`` arrays, each float printed with ``%.9g`` (it reads back as the
  same float), stored transposed (``[in][out]``) so the inner loop runs over outputs and
  vectorizes; inputs that are exactly 0 (half of every ReLU layer) are skipped, which changes
  no result. Each sum runs in float with ``fmaf`` over the inputs in order and adds the bias last:
  the rounding of PyTorch's float32 matrix product, so the two agree to ~1e-7 even for inputs of
  1e3 (a multiply and an add, ``-DQUADRL_POLICY_NO_FMA``, differ by up to 1.5e-4 there). Fast
  where ``fmaf`` is an instruction (``-march=native``/``-mfma`` on x86-64, aarch64, Cortex-M4F/M7).
- The cascade also carries its velocity PID [SPEC 5], in double as the Python one
  (:class:`quadrl.controllers.pose_pid.VelocityPID`: anti-windup clamp, derivative on the measured
  velocity and yaw rate, zero at the first step, tilt setpoints rotated by yaw and clipped to
  30 degrees, plus-shape allocation clipped to [-1, 1]), at ``QUADRL_POLICY_DT_S`` = 1/40 s.
  It needs the absolute yaw ``psi = e_psi + psi_target`` (the velocity estimate and the
  setpoints are world-frame), so it takes the target yaw: ``quadrl_policy_act_target(s, obs,
  target_yaw, action)``; ``quadrl_policy_act`` is that with a target yaw of 0 (both paper tasks).
  The target position is not needed (the velocity PID reads no position).
- The position integral (every learned controller flies with it by default,
  :class:`quadrl.controllers.learned.LearnedController`; :class:`~quadrl.policy.integral.PositionIntegral`)
  is a member of ``quadrl_policy_state``, ``double position_integral[3]`` (m, world axes), zeroed
  by ``quadrl_policy_reset``. ``quadrl_policy_act`` still takes the 12 values: at every call,
  before the network, ``I <- clip(I + e K dt, -L, L)`` where ``|e| <= R`` (``e = obs[0..2]``,
  in double; and where the policy sets a speed condition S, ``|obs[6..8]| <= S`` as well,
  ``QUADRL_POLICY_POSITION_INTEGRAL_SPEED_M_S``; else only the clip), with ``dt = QUADRL_POLICY_DT_S`` (1/40 s; ``-D`` overrides it,
  as for the cascade's PID); the network reads the observation with ``e`` replaced by
  ``(float)(e + I)``; the cascade's velocity PID reads it unshifted. The double arithmetic is
  numpy's (one rounding per operation, nothing contracted), so the integral is the Python one bit
  for bit and the actions agree as the network does (tests/test_export_c.py); ``|e|^2`` is summed
  ``(x^2 + y^2) + z^2``, as :class:`~quadrl.policy.integral.PositionIntegral` sums
  it. The export also defines
  ``quadrl_policy_position_integral(s, out[3])``, ``quadrl_policy_integral_enabled()`` and
  ``quadrl_policy_dt_s()``.

  Without it: ``-DQUADRL_POLICY_NO_INTEGRAL`` builds the same file as the network alone
  (``quadrl.controllers.load(NAME, integral=False)``, the paper's controller; the state keeps a
  zero integral, the interface is the same), and ``export(..., integral=False)`` writes a file
  with no integral code. A macro rather
  than only an export option [chosen]: one file serves both controllers and the deployer picks at
  build time, without quadrl at hand; the export option is there for ONNX, which has no build step.

- The adaptive controller (``adaptive``, :mod:`quadrl.policy.history`) keeps its window in the
  state too: ``float window_obs[K][12]`` and ``float window_act[K][4]`` (newest first).
  ``quadrl_policy_act`` still takes the 12 values; it builds the network's ``12 + 16 K + 1``
  inputs (the observation as the network reads it, shifted by the integral, then the window,
  then the period ``(float)(QUADRL_POLICY_DT_S / 0.025)``), runs the network, and pushes what it
  read and the action into the window. At the first step after ``quadrl_policy_reset`` the window
  is that first observation ``K`` times and actions 0, as in Python. The period entry makes the
  control rate an input: the export's rate (``quadrl export --control-hz``, 40 Hz by default) or
  ``-DQUADRL_POLICY_DT_S``. ``quadrl_policy_network`` then takes the full input row;
  ``quadrl_policy_input_size()`` and ``quadrl_policy_history()`` say its layout.
- A policy whose file asks for a symmetry (:mod:`quadrl.policy.symmetry`) acts through
  ``symmetric_network``: ``quadrl_policy_network`` on the input row and on each of its mirror
  images (``MIRROR_SIGN[k] * in[MIRROR_SOURCE[k]]``), the action their average (the half turn:
  ``0.5f * (a[k] + b[MIRROR_ACTION[k]])``); ``quadrl_policy_network`` stays the network alone.
- A policy whose file asks for a motor allocation (:mod:`quadrl.policy.allocation`) keeps its
  state in ``double motor_efficiency[4]`` and ``double mean_command[4]`` (1 after
  ``quadrl_policy_reset``): after the network (and the window's push, which keeps the network's
  action), ``motor_allocation`` steps them in double, numpy's operations in their order, and
  overwrites the action with the re-scaled commands. ``quadrl_policy_motor_allocation(s, out[8])``
  reads the state (the ONNX ``allocation`` layout); ``-DQUADRL_POLICY_NO_ALLOCATION`` sends the
  network's commands as they are. A policy trained with ``allocation_input`` also reads
  ``(float)(1.0 - motor_efficiency[k])`` at the end of its input row, before this step's update, as
  in Python; its file refuses ``-DQUADRL_POLICY_NO_ALLOCATION`` with ``#error`` (its network needs them).
- Every export with a control period (cascade, integral, window, allocation) defines ``quadrl_policy_dt_s()``.

Constants of the PID (allocation, tilt limit, anti-windup, setpoint scales) and of the position
integral (gain, radius, limit) are printed from the Python modules that define them, so the two
cannot drift apart.
"""

from __future__ import annotations

import ctypes
import json
import math
import re
import shutil
import subprocess
import textwrap
from pathlib import Path

import numpy as np

from quadrl import __version__
from quadrl.controllers.base import Targets, check_observations
from quadrl.controllers.pid import ALLOCATION, INTEGRAL_LIMIT, MAX_TILT_SETPOINT_RAD
from quadrl.controllers.velocity_commands import VELOCITY_SCALE_M_S, YAW_RATE_SCALE_RAD_S
from quadrl.deploy.policy import (ACTION_SIZE, CONTROL_DT_S, OBS_SIZE, ExportedPolicy, symmetry_rule, window_rule,
                                  window_size)
from quadrl.policy.allocation import COMMAND_EPS, STATE_SIZE, YAW_PATTERN, AllocationSettings
from quadrl.policy.history import ACT_WIDTH, DEFICIT_WIDTH, OBS_WIDTH, PERIOD_SCALE_S
from quadrl.policy.integral import DEFAULT_INTEGRAL, IntegralSettings
from quadrl.policy.symmetry import ELEMENTS, mirror_tables

__all__ = ["CFLAGS", "CONTROL_DT_S", "CController", "CPolicy", "c_double", "c_float", "c_paths", "compile_shared", "to_c"]
# CONTROL_DT_S (from quadrl.deploy.policy): the period the cascade's velocity PID and the position
# integral are stepped with [SPEC 5: 40 Hz].
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror")
"""The flags the generated code is tested with (it compiles warning-free under them)."""
_STEM = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]*$")


def c_float(x) -> str:
    """A float32 as a C float literal that reads back as the same float (``%.9g``)."""
    x = float(np.float32(x))
    if not math.isfinite(x):
        raise ValueError(f"cannot write the non-finite weight {x!r} as C")
    s = "%.9g" % x
    if not any(ch in s for ch in ".e"):
        s += ".0"
    return s + "f"


def c_double(x: float) -> str:
    """A double as a C literal that reads back as the same double (``%.17g``); inf as HUGE_VAL."""
    x = float(x)
    if math.isinf(x):
        return "HUGE_VAL" if x > 0 else "-HUGE_VAL"
    if math.isnan(x):
        raise ValueError("cannot write NaN as a C constant")
    s = "%.17g" % x
    if not any(ch in s for ch in ".e"):
        s += ".0"
    return s


def _comment_lines(text: str) -> list[str]:
    """Text safe inside a C block comment: no ``*/``, no trigraph (``??x``)."""
    safe = text.replace("*/", "* /").replace("??", "? ?")
    return [f" * {line}".rstrip() for line in safe.splitlines()]


def _array(name: str, values: np.ndarray, per_line: int = 8) -> str:
    """``static const float NAME[a][b] = {...};`` for a 1-D or 2-D float32 array."""
    values = np.asarray(values, dtype=np.float32)
    dims = "".join(f"[{d}]" for d in values.shape)

    def row(v: np.ndarray, indent: str) -> str:
        items = [c_float(x) for x in v]
        lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
        return indent + f",\n{indent}".join(lines)

    if values.ndim == 1:
        body = row(values, "    ")
    else:
        body = ",\n".join("    {\n" + row(r, "        ") + "\n    }" for r in values)
    return f"static const float {name}{dims} = {{\n{body}\n}};\n"


def _guard(stem: str) -> str:
    return "QUADRL_" + re.sub(r"[^A-Za-z0-9]", "_", stem).upper() + "_H"


def _network_code(policy: ExportedPolicy) -> tuple[str, str]:
    """Weight arrays and the body of ``quadrl_policy_network`` (its input is ``obs``, 12 values or
    the adaptive controller's row)."""
    arrays, body = [], []
    widths = [layer.weight.shape[0] for layer in policy.layers]
    body.append("    int i, j;")
    for k in range(len(policy.layers) - 1):
        body.append(f"    float h{k}[{widths[k]}];")
    body.append(f"    float m[{ACTION_SIZE}];")
    current = "obs"
    for k, layer in enumerate(policy.layers):
        n_out, n_in = layer.weight.shape
        arrays.append(f"/* layer {k}: {n_in} -> {n_out}, {layer.activation}; weight stored transposed [in][out] */\n")
        arrays.append(_array(f"W{k}", layer.weight.T))
        arrays.append(_array(f"B{k}", layer.bias))
        out = "m" if k == len(policy.layers) - 1 else f"h{k}"
        body += [
            f"    /* layer {k}: {n_in} -> {n_out}, {layer.activation} */",
            f"    for (i = 0; i < {n_out}; ++i) {out}[i] = 0.0f;",
            f"    for (j = 0; j < {n_in}; ++j) {{",
            f"        const float x = {current}[j];",
            "        if (x == 0.0f) continue; /* exact: w * 0 adds nothing */",
            f"        for (i = 0; i < {n_out}; ++i) {out}[i] = QUADRL_MAC({out}[i], W{k}[j][i], x);",
            "    }",
            f"    for (i = 0; i < {n_out}; ++i) {out}[i] += B{k}[i];",
        ]
        if layer.activation == "relu":
            body.append(f"    for (i = 0; i < {n_out}; ++i) {out}[i] = {out}[i] > 0.0f ? {out}[i] : 0.0f;")
        elif layer.activation == "tanh":
            body.append(f"    for (i = 0; i < {n_out}; ++i) {out}[i] = tanhf({out}[i]);")
        elif layer.activation != "none":
            raise ValueError(f"layer {k}: activation {layer.activation!r} has no C form")
        current = out
    if policy.layers[-1].activation != "tanh":
        raise ValueError("the policy's last layer must end in tanh (the deterministic action, SPEC 7)")
    body.append(f"    for (i = 0; i < {ACTION_SIZE}; ++i) out[i] = m[i];")
    return "".join(arrays), "\n".join(body)


def _allocation_rows() -> list[str]:
    """``a_i = sum_j Delta_ij delta_j`` written out from :data:`ALLOCATION` [SPEC 5]."""
    rows = []
    for i, coefficients in enumerate(ALLOCATION):
        terms = []
        for j, c in enumerate(coefficients):
            if c == 0.0:
                continue
            sign = "-" if c < 0 else "+"
            magnitude = "" if abs(c) == 1.0 else f"{c_double(abs(c))} * "
            terms.append((sign, f"{magnitude}delta[{j}]"))
        expr = ("-" if terms[0][0] == "-" else "") + terms[0][1] + "".join(f" {s} {t}" for s, t in terms[1:])
        rows.append(f"    a[{i}] = {expr};")
    return rows


def _pid_code(policy: ExportedPolicy) -> str:
    g = policy.velocity_gains

    def term(kp, ki, kd, what):
        bound = INTEGRAL_LIMIT / ki if ki > 0.0 else math.inf
        return f"    {{{c_double(kp)}, {c_double(ki)}, {c_double(kd)}, {c_double(bound)}}}, /* {what} */"

    xy = (g.kp_xy, g.ki_xy, g.kd_xy)
    rp = (g.kp_rp, g.ki_rp, g.kd_rp)
    terms = [term(*xy, "x velocity -> pitch/roll"), term(*xy, "y velocity -> pitch/roll"),
             term(g.kp_z, g.ki_z, g.kd_z, "z velocity -> throttle"), term(*rp, "roll"), term(*rp, "pitch"),
             term(g.kp_yaw, g.ki_yaw, g.kd_yaw, "yaw rate -> yaw")]
    return "\n".join([
        "/* Velocity PID [SPEC 5], as quadrl.controllers.pose_pid.VelocityPID with the policy's gains:",
        " * u = kp e + ki integral(e dt) + kd d, the integral clamped to |ki integral| <= 1 (bound = 1/ki). */",
        "typedef struct { double kp, ki, kd, bound; } pid_gains;",
        "static const pid_gains PID[6] = {",
        *terms,
        "};",
        "enum { PID_VX, PID_VY, PID_VZ, PID_ROLL, PID_PITCH, PID_YAW_RATE };",
        f"static const double PI = {c_double(math.pi)};",
        f"static const double TWO_PI = {c_double(2.0 * math.pi)};",
        f"static const double MAX_TILT_RAD = {c_double(MAX_TILT_SETPOINT_RAD)}; /* 30 degrees */",
        f"static const double VELOCITY_SCALE_M_S = {c_double(VELOCITY_SCALE_M_S)};",
        f"static const double YAW_RATE_SCALE_RAD_S = {c_double(YAW_RATE_SCALE_RAD_S)};",
        "",
        "static double pid_step(double *integral, const pid_gains *g, double error, double derivative)",
        "{",
        "    double v = *integral + error * QUADRL_POLICY_DT_S;",
        "    if (v > g->bound) v = g->bound;",
        "    else if (v < -g->bound) v = -g->bound;",
        "    *integral = v;",
        "    return g->kp * error + g->ki * v + g->kd * derivative;",
        "}",
        "",
        "static double clip(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }",
        "",
        "/* (a + pi) mod 2 pi - pi, the remainder taking the divisor's sign (numpy's %). */",
        "static double wrap_angle(double a)",
        "{",
        "    double r = fmod(a + PI, TWO_PI);",
        "    if (r < 0.0) r += TWO_PI;",
        "    return r - PI;",
        "}",
        "",
        "void quadrl_policy_act_target(quadrl_policy_state *s, const float obs[12], float target_yaw, float action[4])",
        "{",
        *(["    float in[12], net[4];"] if policy.integral else ["    float net[4];"]),
        "    double sp[4], v[3], command[3], delta[4], a[4], accel[3], yaw_accel, yaw_rate;",
        "    double roll = obs[4], pitch = obs[5], yaw = wrap_angle((double)obs[3] + (double)target_yaw);",
        "    double x = obs[6], y = obs[7], z = obs[8];",
        "    double cr = cos(roll), cp = cos(pitch), cy = cos(yaw), sr = sin(roll), sp_ = sin(pitch), sy = sin(yaw);",
        "    double forward, left, roll_sp, pitch_sp;",
        "    int k;",
        *(["    position_integral_input(s, obs, in); /* the network reads the shifted error; the PID below, obs */",
           "    quadrl_policy_network(in, net);"] if policy.integral else ["    quadrl_policy_network(obs, net);"]),
        "    for (k = 0; k < 4; ++k) sp[k] = clip((double)net[k], -1.0, 1.0);",
        "    for (k = 0; k < 3; ++k) sp[k] *= VELOCITY_SCALE_M_S;",
        "    sp[3] *= YAW_RATE_SCALE_RAD_S;",
        "    /* World-frame velocity R(roll, pitch, yaw) (u, v, w), ZYX. */",
        "    v[0] = cy * cp * x + (cy * sp_ * sr - sy * cr) * y + (cy * sp_ * cr + sy * sr) * z;",
        "    v[1] = sy * cp * x + (sy * sp_ * sr + cy * cr) * y + (sy * sp_ * cr - cy * sr) * z;",
        "    v[2] = -sp_ * x + cp * sr * y + cp * cr * z;",
        "    yaw_rate = obs[11];",
        "    if (s->steps == 0) { /* no previous measurement: derivative 0 */",
        "        for (k = 0; k < 3; ++k) s->previous_velocity[k] = v[k];",
        "        s->previous_yaw_rate = yaw_rate;",
        "    }",
        "    /* Derivative of the error = - derivative of the measurement (setpoints are steps). */",
        "    for (k = 0; k < 3; ++k) accel[k] = (v[k] - s->previous_velocity[k]) / QUADRL_POLICY_DT_S;",
        "    yaw_accel = (yaw_rate - s->previous_yaw_rate) / QUADRL_POLICY_DT_S;",
        "    for (k = 0; k < 3; ++k) s->previous_velocity[k] = v[k];",
        "    s->previous_yaw_rate = yaw_rate;",
        "    for (k = 0; k < 3; ++k) command[k] = pid_step(&s->integral[PID_VX + k], &PID[PID_VX + k], sp[k] - v[k], -accel[k]);",
        "    delta[3] = pid_step(&s->integral[PID_YAW_RATE], &PID[PID_YAW_RATE], sp[3] - yaw_rate, -yaw_accel);",
        "    /* Horizontal commands -> tilt setpoints in the heading frame: +pitch forward, +roll right. */",
        "    forward = cy * command[0] + sy * command[1];",
        "    left = -sy * command[0] + cy * command[1];",
        "    roll_sp = clip(-left, -MAX_TILT_RAD, MAX_TILT_RAD);",
        "    pitch_sp = clip(forward, -MAX_TILT_RAD, MAX_TILT_RAD);",
        "    delta[0] = command[2]; /* throttle */",
        "    delta[1] = pid_step(&s->integral[PID_ROLL], &PID[PID_ROLL], roll_sp - roll, -(double)obs[9]);",
        "    delta[2] = pid_step(&s->integral[PID_PITCH], &PID[PID_PITCH], pitch_sp - pitch, -(double)obs[10]);",
        "    /* Plus-shape allocation [SPEC 5], then clipped to [-1, 1]. */",
        *_allocation_rows(),
        "    for (k = 0; k < 4; ++k) action[k] = (float)clip(a[k], -1.0, 1.0);",
        "    s->steps += 1;",
        "}",
        "",
        "void quadrl_policy_act(quadrl_policy_state *s, const float obs[12], float action[4])",
        "{",
        "    quadrl_policy_act_target(s, obs, 0.0f, action);",
        "}",
        "",
        "void quadrl_policy_reset(quadrl_policy_state *s)",
        "{",
        "    int k;",
        "    for (k = 0; k < 6; ++k) s->integral[k] = 0.0;",
        "    for (k = 0; k < 3; ++k) s->previous_velocity[k] = 0.0;",
        "    s->previous_yaw_rate = 0.0;",
        *(["    for (k = 0; k < 3; ++k) s->position_integral[k] = 0.0;"] if policy.integral else []),
        "    s->steps = 0;",
        "}",
        "",
    ])


def _act_and_reset(act_body: list[str], reset_body: list[str]) -> list[str]:
    """``quadrl_policy_act`` and ``quadrl_policy_reset`` of a motor policy around their bodies
    (both count the steps, which the first step's special cases read)."""
    return ["void quadrl_policy_act(quadrl_policy_state *s, const float obs[12], float action[4])", "{",
            *act_body, "    s->steps += 1;", "}", "",
            "void quadrl_policy_reset(quadrl_policy_state *s)", "{", *reset_body, "    s->steps = 0;", "}", ""]


def _action_function(policy: ExportedPolicy) -> str:
    """What turns the network's input into the action: the network, or its average with its mirror image."""
    return "quadrl_policy_network" if policy.symmetry is None else "symmetric_network"


def _symmetry_code(policy: ExportedPolicy) -> str:
    """``symmetric_network``: the network on the input and on each of its mirror images, the actions
    averaged (:mod:`quadrl.policy.symmetry`), in float as Python: the half turn
    ``0.5f * (a[k] + b[P[k]])``, the group of four ``0.25f * ((a[k] + b[P_b[k]]) + (c[P_c[k]] + d[P_d[k]]))``."""
    tables = mirror_tables(policy.symmetry, policy.history, policy.allocation_input)
    width = len(tables[0][0])

    def table(values, fmt):
        return textwrap.fill(", ".join(fmt(v) for v in values), width=96, initial_indent="    ", subsequent_indent="    ")
    suffixes = ["" if j == 0 else f"_{name.upper().replace('-', '_')}" for j, name in enumerate(ELEMENTS[policy.symmetry])]
    lines = []
    for suffix, name, (source, sign, action_source) in zip(suffixes, ELEMENTS[policy.symmetry], tables):
        lines += [
            f"/* The {name} mirror (quadrl.policy.symmetry): mirrored input k = MIRROR{suffix}_SIGN[k] * in[MIRROR{suffix}_SOURCE[k]]. */",
            f"static const int MIRROR{suffix}_SOURCE[{width}] = {{", table(source, str), "};",
            f"static const float MIRROR{suffix}_SIGN[{width}] = {{", table(sign, lambda v: "1.0f" if v > 0 else "-1.0f"), "};",
            f"static const int MIRROR{suffix}_ACTION[4] = {{{', '.join(str(int(v)) for v in action_source)}}};",
            ""]
    names = "bcd"[:len(tables)]
    lines += [
        f"static void symmetric_network(const float in[{width}], float action[4])",
        "{",
        f"    float mirrored[{width}], a[4], {', '.join(f'{x}[4]' for x in names)};",
        "    int k;",
        "    quadrl_policy_network(in, a);"]
    for suffix, x in zip(suffixes, names):
        lines += [f"    for (k = 0; k < {width}; ++k) mirrored[k] = in[MIRROR{suffix}_SOURCE[k]] * MIRROR{suffix}_SIGN[k];",
                  f"    quadrl_policy_network(mirrored, {x});"]
    if len(tables) == 1:
        lines.append("    for (k = 0; k < 4; ++k) action[k] = 0.5f * (a[k] + b[MIRROR_ACTION[k]]);")
    else:
        s1, s2 = suffixes[1], suffixes[2]
        lines += ["    for (k = 0; k < 4; ++k)",
                  f"        action[k] = 0.25f * ((a[k] + b[MIRROR_ACTION[k]]) + (c[MIRROR{s1}_ACTION[k]] + d[MIRROR{s2}_ACTION[k]]));"]
    return "\n".join([*lines, "}", ""])


_ALLOCATE = "    motor_allocation(s, obs, action); /* last: the motors get the re-scaled commands */"
_ALLOCATION_RESET = ["    for (k = 0; k < 4; ++k) s->motor_efficiency[k] = s->mean_command[k] = 1.0;"]


def _motor_code(policy: ExportedPolicy) -> str:
    mirror = [_symmetry_code(policy)] if policy.symmetry is not None else []
    act = _action_function(policy)
    allocated = policy.allocation_settings is not None
    allocate, allocation_reset = ([_ALLOCATE], _ALLOCATION_RESET) if allocated else ([], [])
    if policy.history is not None:
        return "\n".join([*mirror, _windowed_motor_code(policy)])
    if not policy.integral:
        return "\n".join([*mirror, *_act_and_reset([f"    {act}(obs, action);", *allocate],
                                                    ["    int k;", *allocation_reset] if allocated else [])])
    return "\n".join([*mirror, *_act_and_reset(
        ["    float in[12];",
         "    position_integral_input(s, obs, in); /* first: the network reads this step's integral */",
         f"    {act}(in, action);", *allocate],
        ["    int k;", "    for (k = 0; k < 3; ++k) s->position_integral[k] = 0.0;", *allocation_reset])])


def _windowed_motor_code(policy: ExportedPolicy) -> str:
    """``quadrl_policy_act`` of the adaptive controller: the integral (where carried), the
    window's input row, the network, and the push, as :class:`~quadrl.policy.inputs.ActorInputs`."""
    k = policy.history
    width = policy.input_size
    allocated = policy.allocation_settings is not None
    deficits = policy.allocation_input
    period_at = width - 1 - (DEFICIT_WIDTH if deficits else 0)
    obs_start, act_start = OBS_WIDTH, OBS_WIDTH + k * OBS_WIDTH
    seen = (["    position_integral_input(s, obs, seen); /* first: the network reads this step's integral */"]
            if policy.integral else [f"    for (k = 0; k < {OBS_WIDTH}; ++k) seen[k] = obs[k];"])
    lines = [
        "/* The adaptive controller's window (quadrl.policy.history.HistoryWindow): the network reads",
        f" * seen (12), o_(t-1) .. o_(t-{k}) (12 each), a_(t-1) .. a_(t-{k}) (4 each), newest first, and the period"
        + (", then the motor allocation's estimated deficits 1 - e (4), as its state holds them before this step's update. */"
           if deficits else ". */"),
        f"static void window_input({'' if k else 'const '}quadrl_policy_state *s, const float seen[{OBS_WIDTH}], float in[{width}])",
        "{",
    ]
    if k:
        lines += [
            "    int j, k;",
            "    if (s->steps == 0) { /* the first step of a flight: the window holds what is seen now, actions 0 */",
            f"        for (j = 0; j < {k}; ++j) {{",
            f"            for (k = 0; k < {OBS_WIDTH}; ++k) s->window_obs[j][k] = seen[k];",
            f"            for (k = 0; k < {ACT_WIDTH}; ++k) s->window_act[j][k] = 0.0f;",
            "        }",
            "    }",
            f"    for (k = 0; k < {OBS_WIDTH}; ++k) in[k] = seen[k];",
            f"    for (j = 0; j < {k}; ++j) for (k = 0; k < {OBS_WIDTH}; ++k) in[{obs_start} + {OBS_WIDTH} * j + k] = s->window_obs[j][k];",
            f"    for (j = 0; j < {k}; ++j) for (k = 0; k < {ACT_WIDTH}; ++k) in[{act_start} + {ACT_WIDTH} * j + k] = s->window_act[j][k];",
        ]
    else:
        lines += ["    int k;", *([] if deficits else ["    (void)s;"]), f"    for (k = 0; k < {OBS_WIDTH}; ++k) in[k] = seen[k];"]
    lines += [
        f"    in[{period_at}] = (float)(QUADRL_POLICY_DT_S / QUADRL_POLICY_PERIOD_SCALE_S); /* the control period / 25 ms */",
        *([f"    for (k = 0; k < {DEFICIT_WIDTH}; ++k) in[{period_at + 1} + k] = (float)(1.0 - s->motor_efficiency[k]); /* as numpy: in double, one rounding */"]
          if deficits else []),
        "}",
        "",
    ]
    if k:
        lines += [
            "/* After the step: what the network read and the action it gave enter at the front. */",
            f"static void window_push(quadrl_policy_state *s, const float seen[{OBS_WIDTH}], const float action[{ACT_WIDTH}])",
            "{",
            "    int j, k;",
            f"    for (j = {k - 1}; j > 0; --j) {{",
            f"        for (k = 0; k < {OBS_WIDTH}; ++k) s->window_obs[j][k] = s->window_obs[j - 1][k];",
            f"        for (k = 0; k < {ACT_WIDTH}; ++k) s->window_act[j][k] = s->window_act[j - 1][k];",
            "    }",
            f"    for (k = 0; k < {OBS_WIDTH}; ++k) s->window_obs[0][k] = seen[k];",
            f"    for (k = 0; k < {ACT_WIDTH}; ++k) s->window_act[0][k] = action[k] < -1.0f ? -1.0f : (action[k] > 1.0f ? 1.0f : action[k]);",
            "}",
            "",
        ]
    lines += _act_and_reset(
        [f"    float seen[{OBS_WIDTH}], in[{width}];",
         *(["    int k;"] if not policy.integral else []),
         *seen,
         "    window_input(s, seen, in);",
         f"    {_action_function(policy)}(in, action);",
         *(["    window_push(s, seen, action);"] if k else []),
         *([_ALLOCATE] if allocated else [])],
        [*(["    int j, k;"] if k else (["    int k;"] if policy.integral or allocated else [])),
         *(["    for (k = 0; k < 3; ++k) s->position_integral[k] = 0.0;"] if policy.integral else []),
         *(_ALLOCATION_RESET if allocated else []),
         *([f"    for (j = 0; j < {k}; ++j) for (k = 0; k < {OBS_WIDTH}; ++k) s->window_obs[j][k] = 0.0f;",
            f"    for (j = 0; j < {k}; ++j) for (k = 0; k < {ACT_WIDTH}; ++k) s->window_act[j][k] = 0.0f;"] if k else [])])
    lines += [
        f"int quadrl_policy_input_size(void) {{ return {width}; }}",
        "",
        f"int quadrl_policy_history(void) {{ return {k}; }}",
        "",
    ]
    if k:
        size = window_size(k)
        lines += [
            f"void quadrl_policy_window(const quadrl_policy_state *s, float out[{size}])",
            "{",
            "    int j, k;",
            f"    for (j = 0; j < {k}; ++j) for (k = 0; k < {OBS_WIDTH}; ++k) out[{OBS_WIDTH} * j + k] = s->window_obs[j][k];",
            f"    for (j = 0; j < {k}; ++j) for (k = 0; k < {ACT_WIDTH}; ++k) out[{k * OBS_WIDTH} + {ACT_WIDTH} * j + k] = s->window_act[j][k];",
            f"    out[{size - 1}] = s->steps > 0 ? 1.0f : 0.0f;",
            "}",
            "",
        ]
    return "\n".join(lines)


def _window_doc(policy: ExportedPolicy) -> str:
    """The header's account of the adaptive controller's window, from the Python layout."""
    k = policy.history
    return "\n".join([
        "",
        f"History window (quadrl.policy.history, K = {k} steps): quadrl_policy_network reads",
        f"QUADRL_POLICY_INPUT_SIZE = {policy.input_size} floats, built by quadrl_policy_act from obs and the state:",
        textwrap.fill(window_rule(k, policy.dt_s, policy.allocation_input) + ".", width=96),
        "In C: seen = obs with the integral's shift; the window is s->window_obs[0..K-1] and",
        "s->window_act[0..K-1] (newest first), filled at the first step after quadrl_policy_reset; the",
        "period is (float)(QUADRL_POLICY_DT_S / QUADRL_POLICY_PERIOD_SCALE_S): build with",
        "-DQUADRL_POLICY_DT_S=<your period> to fly at another rate (trained at 40 and 100 Hz).",
    ])


def _enabled_code(what: str, macro: str) -> list[str]:
    """``quadrl_policy_WHAT_enabled``: 1, or 0 where the file is built with ``-DMACRO``."""
    return [f"int quadrl_policy_{what}_enabled(void)", "{", f"#ifndef {macro}", "    return 1;", "#else", "    return 0;",
            "#endif", "}", ""]


def _integral_code(speed_condition: bool = False) -> str:
    """The position integral [quadrl.policy.integral.PositionIntegral], in double
    as numpy computes it: the step ``e * (K * dt)`` added where ``|e| <= R`` (and, with
    ``speed_condition``, the observed speed is within S; 0.0 elsewhere), then clipped; the
    network's input is the observation with ``e`` replaced by ``(float)(e + I)``."""
    at_rest = ([" * and only while |(u, v, w)| = |obs[6..8]| <= S (the vehicle at rest: no wind-up on the way in),"]
               if speed_condition else [])
    speed = (["    const double u[3] = {obs[6], obs[7], obs[8]};",
              "    const int inside = sqrt((e[0] * e[0] + e[1] * e[1]) + e[2] * e[2]) <= QUADRL_POLICY_POSITION_INTEGRAL_RADIUS_M",
              "        && sqrt((u[0] * u[0] + u[1] * u[1]) + u[2] * u[2]) <= QUADRL_POLICY_POSITION_INTEGRAL_SPEED_M_S;"]
             if speed_condition else
             ["    const int inside = sqrt((e[0] * e[0] + e[1] * e[1]) + e[2] * e[2]) <= QUADRL_POLICY_POSITION_INTEGRAL_RADIUS_M;"])
    return "\n".join([
        "/* Position integral (quadrl.policy.integral.PositionIntegral), in double as in Python:",
        " * I <- clip(I + e K dt, -L, L), the step only where |e| <= R (e = obs[0..2]),",
        *at_rest,
        " * from I = 0 at the reset; then in = obs with in[0..2] = (float)(e + I): what the network reads. */",
        "static void position_integral_input(quadrl_policy_state *s, const float obs[12], float in[12])",
        "{",
        "    int k;",
        "#ifndef QUADRL_POLICY_NO_INTEGRAL",
        "    const double e[3] = {obs[0], obs[1], obs[2]};",
        "    const double gain_dt = QUADRL_POLICY_POSITION_INTEGRAL_GAIN * QUADRL_POLICY_DT_S;",
        *speed,
        "    for (k = 0; k < 3; ++k) {",
        "        double v = s->position_integral[k] + (inside ? e[k] * gain_dt : 0.0);",
        "        if (v > QUADRL_POLICY_POSITION_INTEGRAL_LIMIT_M) v = QUADRL_POLICY_POSITION_INTEGRAL_LIMIT_M;",
        "        else if (v < -QUADRL_POLICY_POSITION_INTEGRAL_LIMIT_M) v = -QUADRL_POLICY_POSITION_INTEGRAL_LIMIT_M;",
        "        s->position_integral[k] = v;",
        "        in[k] = (float)(e[k] + v);",
        "    }",
        "#else /* the network alone: I stays 0 */",
        "    (void)s;",
        "    for (k = 0; k < 3; ++k) in[k] = obs[k];",
        "#endif",
        f"    for (k = 3; k < {OBS_SIZE}; ++k) in[k] = obs[k];",
        "}",
        "",
        "void quadrl_policy_position_integral(const quadrl_policy_state *s, double out[3])",
        "{",
        "    int k;",
        "    for (k = 0; k < 3; ++k) out[k] = s->position_integral[k];",
        "}",
        "",
        *_enabled_code("integral", "QUADRL_POLICY_NO_INTEGRAL"),
    ])


def _allocation_code(settings: AllocationSettings) -> str:
    """The motor allocation [quadrl.policy.allocation.MotorAllocation], in double as numpy
    computes it, on the network's action (after the window took it): the state's ``e`` and ``m``
    stepped, the action overwritten with the re-scaled commands (with the settings' options where
    they are on: the yaw pattern out of the excess, the dead band on the applied deficit)."""
    excess = "held[k] / mean - 1.0"
    yaw_free = []
    if settings.yaw_free:
        excess = "excess[k]"
        yaw_free = [
            f"    const double yaw_pattern[4] = {{{', '.join(c_double(v) for v in YAW_PATTERN)}}}; /* the motors' yaw reactions */",
            "    for (k = 0; k < 4; ++k) excess[k] = held[k] / mean - 1.0;",
            "    yaw = ((excess[0] - excess[1]) + (excess[2] - excess[3])) * 0.25; /* the yaw pattern (+, -, +, -) out */",
            "    for (k = 0; k < 4; ++k) excess[k] = excess[k] - yaw * yaw_pattern[k];",
        ]
    applied = ["        sent = one_plus[k] / sqrt(e) - 1.0;"]
    if settings.band:
        applied = [
            "        deficit = (1.0 - e) - QUADRL_POLICY_ALLOCATION_BAND; /* the deficit beyond the band, stretched */",
            "        applied = 1.0 - (deficit < 0.0 ? 0.0 : deficit) / (1.0 - QUADRL_POLICY_ALLOCATION_BAND);",
            "        sent = one_plus[k] / sqrt(applied) - 1.0;",
        ]
    declared = ", ".join(["one_plus[4]", "held[4]", *(["excess[4]", "yaw"] if settings.yaw_free else []), "mean", "step", "top"])
    return "\n".join([
        "/* Motor allocation (quadrl.policy.allocation.MotorAllocation), in double as in Python, one",
        " * rounding per operation in its order: m <- m + min(1, dt / T) ((1 + a)^2 - m), h = m + eps,",
        " * where (p^2 + q^2) + r^2 <= G^2: e <- e max(1 - K dt (h / mean(h) - 1), 0); e <- max(e / max(e), F);",
        " * the motors get (float)clip((1 + a) / sqrt(e) - 1, -1, 1). From e = m = 1 at the reset. */",
        "static void motor_allocation(quadrl_policy_state *s, const float obs[12], float action[4])",
        "{",
        "#ifndef QUADRL_POLICY_NO_ALLOCATION",
        f"    double {declared}, average = QUADRL_POLICY_DT_S / QUADRL_POLICY_ALLOCATION_AVERAGE_S;",
        "    const double p = obs[9], q = obs[10], r = obs[11];",
        "    int k;",
        "    if (average > 1.0) average = 1.0;",
        "    for (k = 0; k < 4; ++k) {",
        "        double a = action[k];",
        "        a = a < -1.0 ? -1.0 : (a > 1.0 ? 1.0 : a);",
        "        one_plus[k] = 1.0 + a;",
        "        s->mean_command[k] = s->mean_command[k] + average * (one_plus[k] * one_plus[k] - s->mean_command[k]);",
        "        held[k] = s->mean_command[k] + QUADRL_POLICY_ALLOCATION_EPS;",
        "    }",
        "    mean = ((held[0] + held[1]) + (held[2] + held[3])) * 0.25;",
        "    step = (p * p + q * q) + r * r <= QUADRL_POLICY_ALLOCATION_RATE_GATE * QUADRL_POLICY_ALLOCATION_RATE_GATE",
        "        ? QUADRL_POLICY_ALLOCATION_GAIN * QUADRL_POLICY_DT_S : 0.0;",
        *yaw_free,
        "    for (k = 0; k < 4; ++k) {",
        f"        double factor = 1.0 - step * ({excess});",
        "        s->motor_efficiency[k] = s->motor_efficiency[k] * (factor < 0.0 ? 0.0 : factor);",
        "    }",
        "    top = s->motor_efficiency[0];",
        "    for (k = 1; k < 4; ++k) if (s->motor_efficiency[k] > top) top = s->motor_efficiency[k];",
        "    for (k = 0; k < 4; ++k) {",
        f"        double e = s->motor_efficiency[k] / top, sent{', deficit, applied' if settings.band else ''};",
        "        e = e < QUADRL_POLICY_ALLOCATION_FLOOR ? QUADRL_POLICY_ALLOCATION_FLOOR : e;",
        "        s->motor_efficiency[k] = e;",
        *applied,
        "        action[k] = (float)(sent < -1.0 ? -1.0 : (sent > 1.0 ? 1.0 : sent));",
        "    }",
        "#else /* the network's commands as they are */",
        "    (void)s;",
        "    (void)obs;",
        "    (void)action;",
        "#endif",
        "}",
        "",
        "void quadrl_policy_motor_allocation(const quadrl_policy_state *s, double out[8])",
        "{",
        "    int k;",
        "    for (k = 0; k < 4; ++k) {",
        "        out[k] = s->motor_efficiency[k];",
        "        out[4 + k] = s->mean_command[k];",
        "    }",
        "}",
        "",
        *_enabled_code("allocation", "QUADRL_POLICY_NO_ALLOCATION"),
    ])


def _allocation_doc(dt_s: float, settings: AllocationSettings) -> str:
    """The header's account of the motor allocation, from the Python constants."""
    return "\n".join([
        "",
        "Motor allocation (quadrl.policy.allocation.MotorAllocation; the policy file asks for it): the",
        "state keeps each motor's efficiency estimate e = s->motor_efficiency[0..3] and its averaged",
        "squared command m = s->mean_command[0..3] (double, 1 after quadrl_policy_reset). At every",
        "quadrl_policy_act, after the network (the window keeps the network's action a):",
        "    a <- clip(a, -1, 1);  m <- m + min(1, dt / T) * ((1 + a)^2 - m);  h = m + eps;",
        "    if (p^2 + q^2) + r^2 <= G^2 (obs[9..11]):  e <- e * max(1 - (K * dt) * (h / mean(h) - 1), 0);",
        "    e <- max(e / max(e), F);  action = (float)clip((1 + a) / sqrt(e) - 1, -1, 1)",
        "mean(h) = ((h_1 + h_2) + (h_3 + h_4)) * 0.25. A motor that keeps being asked for more than the",
        "others is taken as weaker; its command is raised so that it gives the thrust the network asks for.",
        f"K = {settings.gain_per_s!r} 1/s, T = {settings.average_s!r} s, G = {settings.rate_gate!r} rad/s, "
        f"F = {settings.floor!r}, eps = {COMMAND_EPS!r}, dt = QUADRL_POLICY_DT_S ({dt_s!r} s by default).",
        *(["yaw_free: the excess h / mean(h) - 1 loses its yaw pattern (+, -, +, -) before e moves."]
          if settings.yaw_free else []),
        *([f"band B = {settings.band!r} (QUADRL_POLICY_ALLOCATION_BAND): the commands are re-scaled by",
           "1 - max(0, (1 - e) - B) / (1 - B) in place of e."] if settings.band else []),
        "In double, one rounding per operation as the Python one (compile in ISO C mode, not -ffast-math).",
        "-DQUADRL_POLICY_NO_ALLOCATION sends the network's commands as they are",
        "(quadrl.controllers.load(NAME, allocation=False)): e and m then stay 1.",
    ])


_DT_CODE = "\n".join(["double quadrl_policy_dt_s(void)", "{", "    return QUADRL_POLICY_DT_S;", "}", ""])
"""``quadrl_policy_dt_s``, defined by every export with a control period."""


def _integral_doc(cascade: bool, dt_s: float = CONTROL_DT_S, settings: IntegralSettings = DEFAULT_INTEGRAL) -> str:
    """The header's account of the position integral, from the Python constants."""
    return "\n".join([
        "",
        "Position integral (quadrl.policy.integral.PositionIntegral; every learned",
        "controller flies with it by default): the state keeps I = s->position_integral[0..2] (double,",
        "m, world axes), 0 after quadrl_policy_reset. At every quadrl_policy_act, before the network:",
        *(["    e = obs[0..2] (in double);  if |e| <= R:  I <- I + e * (K * dt);  then I <- clip(I, -L, L)"]
          if settings.speed_m_s is None else
          ["    e = obs[0..2], u = obs[6..8] (in double);  if |e| <= R and |u| <= S:  I <- I + e * (K * dt);",
           "    then I <- clip(I, -L, L)   (|u| summed as |e|: the vehicle at rest, no wind-up on the way in)"]),
        "and the network reads obs with obs[0..2] replaced by (float)(e + I)"
        + (" (the velocity PID reads obs unshifted)." if cascade else "."),
        f"K = {settings.gain_per_s!r} 1/s, R = {settings.radius_m!r} m, L = {settings.limit_m!r} m, "
        + (f"S = {settings.speed_m_s!r} m/s, " if settings.speed_m_s is not None else "")
        + f"dt = QUADRL_POLICY_DT_S ({dt_s!r} s by default:",
        "call quadrl_policy_act at that rate, or compile with -DQUADRL_POLICY_DT_S=<your period>).",
        "The integral holds the vehicle's offset, not the target's: keep it across target changes",
        "(waypoints) and reset only at the start of a flight. In double, one rounding per operation,",
        "as the Python one (|e|^2 summed (x^2 + y^2) + z^2); compile without contraction of a * b + c",
        "(ISO C mode such as -std=c99, as tested; not -ffast-math) for the same bits.",
        "-DQUADRL_POLICY_NO_INTEGRAL flies the network alone (quadrl.controllers.load(NAME,",
        "integral=False), the paper's controller): I then stays 0.",
    ])


def to_c(policy: ExportedPolicy, stem: str = "quadrl_policy") -> tuple[str, str]:
    """(header, source) of ``policy``; the source includes ``"STEM.h"``."""
    if not _STEM.match(stem):
        raise ValueError(f"C file name {stem!r} must be letters, digits, '_', '.' or '-', starting with a letter or '_'")
    cascade = policy.velocity_gains is not None
    integral = policy.integral
    history = policy.history
    if cascade and history is not None:
        raise ValueError("a cascade policy reads the 12 values alone; it has no history window")
    if cascade and policy.symmetry is not None:
        raise ValueError("a cascade policy's actions are velocity setpoints; the mirror average is for motor actions")
    allocation = policy.allocation_settings
    if cascade and allocation is not None:
        raise ValueError("a cascade policy's actions are velocity setpoints; the motor allocation is for motor actions")
    stepped = cascade or integral or history is not None or allocation is not None  # code that needs the control period
    rate_hz = 1.0 / policy.dt_s
    rate_note = "40 Hz [SPEC 5]" if policy.dt_s == CONTROL_DT_S else f"{rate_hz:g} Hz (quadrl export --control-hz)"
    provenance = policy.provenance
    guard = _guard(stem)
    state_members = ["    unsigned long steps; /* calls of quadrl_policy_act since the last reset */"]
    if cascade:
        state_members += [
            "    double integral[6]; /* PID integrals: x, y, z velocity; roll, pitch; yaw rate */",
            "    double previous_velocity[3]; /* world-frame velocity at the previous step (m/s) */",
            "    double previous_yaw_rate; /* body yaw rate at the previous step (rad/s) */",
        ]
    if integral:
        state_members += ["    double position_integral[3]; /* I (m, world axes): the network reads e + I (see above) */"]
    if history:
        state_members += [
            f"    float window_obs[{history}][{OBS_WIDTH}]; /* o_(t-1) .. o_(t-{history}), newest first, as the network read them */",
            f"    float window_act[{history}][{ACT_WIDTH}]; /* a_(t-1) .. a_(t-{history}), newest first, clipped to [-1, 1] */",
        ]
    if allocation is not None:
        state_members += [
            "    double motor_efficiency[4]; /* e: each motor's efficiency estimate (see above) */",
            "    double mean_command[4]; /* m: each motor's squared command (1 + a)^2, averaged */",
        ]
    action_doc = (
        ["action: 4 normalized motor speeds a_i in [-1, 1] of the plus frame, motor 1 on body +y,",
         "2 on -x, 3 on -y, 4 on +x (torques L (T1 - T3), L (T2 - T4), b (T1 - T2 + T3 - T4));",
         "Omega_i = 5323 (1 + a_i) RPM, clipped to [0, 10646] (SPEC 1)."]
    )
    if cascade:
        action_doc = [
            "quadrl_policy_network gives the policy's velocity setpoints (v_x, v_y, v_z in units of 1 m/s,",
            "world frame, and yaw rate in units of 1 rad/s, each in [-1, 1]); quadrl_policy_act runs them",
            "through the velocity PID and returns the motor actions:",
        ] + action_doc
    header = "\n".join([
        "/* quadrl exported policy: " + policy.controller,
        " *",
        f" * Generated by `quadrl export` (quadrl {__version__}, commit {provenance['commit']}) from",
        f" * {provenance['policy_file']} (sha256 {provenance['policy_sha256']}).",
        " * Plain C99: no allocation, no dependency beyond <math.h> (link with -lm).",
        " *",
        " * obs: 12 floats, in this order (SPEC 3):",
        " *   [0..2] e_x, e_y, e_z  position - target on world axes (m; world z up), scaled to length 1 m",
        " *                         when it is longer (the policies were trained and tested with that)",
        " *   [3]    e_psi          wrap(yaw - target yaw) to [-pi, pi) (rad)",
        " *   [4..5] phi, theta     roll and pitch, ZYX Euler angles (rad)",
        " *   [6..8] u, v, w        body-frame velocity (m/s; body x forward, y left, z up)",
        " *   [9..11] p, q, r       body angular rates (rad/s)",
        *_comment_lines("\n".join(action_doc)),
        *([f" * The velocity PID runs at QUADRL_POLICY_DT_S ({'1/40 s' if policy.dt_s == CONTROL_DT_S else f'{policy.dt_s!r} s'}) and needs the target yaw: call",
           " * quadrl_policy_act_target(s, obs, target_yaw, action); quadrl_policy_act assumes target yaw 0."]
          if cascade else []),
        *(_comment_lines(_integral_doc(cascade, policy.dt_s, policy.integral_settings)) if integral else []),
        *(_comment_lines(_window_doc(policy)) if history is not None else []),
        *(_comment_lines("\n" + textwrap.fill("Symmetric: quadrl_policy_act's action is "
                                              + symmetry_rule(history, policy.symmetry, policy.allocation_input) + ".", width=96))
          if policy.symmetry is not None else []),
        *(_comment_lines(_allocation_doc(policy.dt_s, allocation)) if allocation is not None else []),
        " * Call quadrl_policy_reset at the start of every flight, then quadrl_policy_act once per step.",
        " *",
        " * Provenance:",
        *_comment_lines(json.dumps(provenance, sort_keys=True, indent=1)),
        " */",
        f"#ifndef {guard}",
        f"#define {guard}",
        "",
        "#ifdef __cplusplus",
        'extern "C" {',
        "#endif",
        "",
        f"#define QUADRL_POLICY_OBS_SIZE {OBS_SIZE}",
        f"#define QUADRL_POLICY_ACTION_SIZE {ACTION_SIZE}",
        f'#define QUADRL_POLICY_CONTROLLER "{policy.controller}"',
        f'#define QUADRL_POLICY_SHA256 "{provenance["policy_sha256"]}"',
        *(["#ifndef QUADRL_POLICY_DT_S",
           f"#define QUADRL_POLICY_DT_S {c_double(policy.dt_s)} /* control period (s), {rate_note} */",
           "#endif"] if stepped else []),
        *([f"#define QUADRL_POLICY_HISTORY {history} /* K: steps in the window */",
           f"#define QUADRL_POLICY_INPUT_SIZE {policy.input_size} /* the network's input: 12 + 16 K + 1{' + 4 deficits' if policy.allocation_input else ''} */",
           f"#define QUADRL_POLICY_PERIOD_SCALE_S {c_double(PERIOD_SCALE_S)} /* the period enters as dt / 25 ms */"]
          if history is not None else []),
        *(["/* The position integral's constants (quadrl.policy.integral); see above. */",
           f"#define QUADRL_POLICY_POSITION_INTEGRAL_GAIN {c_double(policy.integral_settings.gain_per_s)} /* K (1/s) */",
           f"#define QUADRL_POLICY_POSITION_INTEGRAL_RADIUS_M {c_double(policy.integral_settings.radius_m)} /* R (m) */",
           f"#define QUADRL_POLICY_POSITION_INTEGRAL_LIMIT_M {c_double(policy.integral_settings.limit_m)} /* L (m) */",
           *([f"#define QUADRL_POLICY_POSITION_INTEGRAL_SPEED_M_S {c_double(policy.integral_settings.speed_m_s)} /* S (m/s) */"]
             if policy.integral_settings.speed_m_s is not None else [])]
          if integral else []),
        *(["/* The motor allocation's constants (quadrl.policy.allocation); see above. */",
           f"#define QUADRL_POLICY_ALLOCATION_GAIN {c_double(allocation.gain_per_s)} /* K (1/s) */",
           f"#define QUADRL_POLICY_ALLOCATION_AVERAGE_S {c_double(allocation.average_s)} /* T (s) */",
           f"#define QUADRL_POLICY_ALLOCATION_RATE_GATE {c_double(allocation.rate_gate)} /* G (rad/s) */",
           f"#define QUADRL_POLICY_ALLOCATION_FLOOR {c_double(allocation.floor)} /* F */",
           f"#define QUADRL_POLICY_ALLOCATION_EPS {c_double(COMMAND_EPS)} /* eps */",
           *([f"#define QUADRL_POLICY_ALLOCATION_BAND {c_double(allocation.band)} /* the dead band on the deficit */"]
             if allocation.band else []),
           *(["#ifdef QUADRL_POLICY_NO_ALLOCATION",
              "#error \"this policy's network reads the motor allocation's estimated deficits (allocation_input): it cannot be built without the allocation\"",
              "#endif"] if policy.allocation_input else [])]
          if allocation is not None else []),
        "",
        "typedef struct {",
        *state_members,
        "} quadrl_policy_state;",
        "",
        "/* Forget everything: a new flight starts. */",
        "void quadrl_policy_reset(quadrl_policy_state *s);",
        "/* One control step: observation -> 4 motor actions in [-1, 1]. */",
        "void quadrl_policy_act(quadrl_policy_state *s, const float obs[12], float action[4]);",
        *(["/* One control step with the target yaw (rad, world frame) the observation's e_psi refers to. */",
           "void quadrl_policy_act_target(quadrl_policy_state *s, const float obs[12], float target_yaw, float action[4]);"]
          if cascade else []),
        "/* The policy network alone (stateless): tanh of the actor's mean. */",
        *(["void quadrl_policy_network(const float obs[12], float out[4]);"] if history is None else
          ["void quadrl_policy_network(const float obs[QUADRL_POLICY_INPUT_SIZE], float out[4]); /* the full row */",
           "/* QUADRL_POLICY_INPUT_SIZE and QUADRL_POLICY_HISTORY, for bindings. */",
           "int quadrl_policy_input_size(void);",
           "int quadrl_policy_history(void);"]),
        *(["/* The window after the last step, as the ONNX export's window state: o_(t-1) .. o_(t-K) (12 each),",
           " * a_(t-1) .. a_(t-K) (4 each), then 1 once a step was taken since the reset (else 0). */",
           f"#define QUADRL_POLICY_WINDOW_SIZE {window_size(history)}",
           "void quadrl_policy_window(const quadrl_policy_state *s, float out[QUADRL_POLICY_WINDOW_SIZE]);"]
          if history else []),
        *(["/* The position integral I after the last quadrl_policy_act (m). */",
           "void quadrl_policy_position_integral(const quadrl_policy_state *s, double out[3]);",
           "/* 1, or 0 where built with -DQUADRL_POLICY_NO_INTEGRAL (the network alone). */",
           "int quadrl_policy_integral_enabled(void);"] if integral else []),
        *(["/* The motor allocation after the last quadrl_policy_act, as the ONNX export's allocation state:",
           " * e_1 .. e_4 (the efficiency estimates), then m_1 .. m_4 (the averaged squared commands). */",
           "void quadrl_policy_motor_allocation(const quadrl_policy_state *s, double out[8]);",
           "/* 1, or 0 where built with -DQUADRL_POLICY_NO_ALLOCATION (the network's commands as they are). */",
           "int quadrl_policy_allocation_enabled(void);"] if allocation is not None else []),
        *([f"/* QUADRL_POLICY_DT_S as compiled: the control period the {'integral' if integral and history is None else 'state'} is stepped with (s). */",
           "double quadrl_policy_dt_s(void);"] if stepped else []),
        "/* sizeof(quadrl_policy_state), for bindings that allocate it themselves. */",
        "int quadrl_policy_state_bytes(void);",
        "",
        "#ifdef __cplusplus",
        "}",
        "#endif",
        "",
        f"#endif /* {guard} */",
        "",
    ])
    arrays, network_body = _network_code(policy)
    source = "\n".join([
        f"/* quadrl exported policy: {policy.controller}; see {stem}.h. Generated, do not edit. */",
        "#include <math.h>",
        "",
        f'#include "{stem}.h"',
        "",
        "/* acc + w x with one rounding (fmaf, C99): the order and rounding of PyTorch's float32",
        " * matrix product (sum over inputs in order, the bias last), so the results agree to ~1e-7",
        " * even for inputs of 1e3. Fast where the compiler inlines fmaf as an instruction (x86-64",
        " * with -mfma or -march=native, aarch64, Cortex-M4F/M7); elsewhere it is a library call.",
        " * -DQUADRL_POLICY_NO_FMA rounds twice instead (faster without hardware FMA; results then",
        " * differ from PyTorch by up to ~1e-4 for inputs of 1e3, ~1e-6 for inputs of 1). */",
        "/* No fused a * b + c where the code does not ask for it (clang contracts by default; GCC",
        " * does not in ISO C mode): the results then do not depend on the target's flags. */",
        "#if defined(__clang__)",
        "#pragma STDC FP_CONTRACT OFF",
        "#endif",
        "#ifdef QUADRL_POLICY_NO_FMA",
        "#define QUADRL_MAC(acc, w, x) ((acc) + (w) * (x))",
        "#else",
        "#define QUADRL_MAC(acc, w, x) fmaf((w), (x), (acc))",
        "#endif",
        "",
        arrays,
        ("void quadrl_policy_network(const float obs[12], float out[4])" if history is None else
         "void quadrl_policy_network(const float obs[QUADRL_POLICY_INPUT_SIZE], float out[4])"),
        "{",
        network_body,
        "}",
        "",
        "int quadrl_policy_state_bytes(void)",
        "{",
        "    return (int)sizeof(quadrl_policy_state);",
        "}",
        "",
        *([_integral_code(policy.integral_settings.speed_m_s is not None)] if integral else []),
        *([_allocation_code(allocation)] if allocation is not None else []),
        *([_DT_CODE] if stepped else []),
        _pid_code(policy) if cascade else _motor_code(policy),
    ])
    return header, source


def c_paths(out: str | Path) -> tuple[Path, Path]:
    """(``.c``, ``.h``) for ``--out``: ``DIR/NAME.c`` or ``DIR/NAME`` give ``NAME.c`` and ``NAME.h``."""
    out = Path(out)
    if out.suffix not in ("", ".c"):
        raise ValueError(f"--out {out}: a C export is a .c file (its .h is written beside it); use NAME.c")
    source = out if out.suffix == ".c" else out.with_name(out.name + ".c")
    if not _STEM.match(source.stem):
        raise ValueError(f"--out {out}: the C file's name must be letters, digits, '_', '.' or '-' "
                         "(it is #included by that name)")
    return source, source.with_suffix(".h")


# ------------------------------------------------------------------------------------- running it
def compile_shared(source: str | Path, library: str | Path, flags: tuple[str, ...] = CFLAGS) -> Path:
    """Compile an exported ``.c`` into a shared library with the system C compiler."""
    cc = shutil.which("cc")
    if cc is None:
        raise ValueError("no C compiler `cc` on PATH; install one (e.g. gcc) to build the exported C")
    library = Path(library)
    library.parent.mkdir(parents=True, exist_ok=True)
    command = [cc, *flags, "-fPIC", "-shared", str(source), "-o", str(library), "-lm"]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise ValueError(f"`{' '.join(command)}` failed:\n{done.stderr.strip()}")
    return library


def _bind_state(lib, reader: str, enabled: str) -> bool:
    """Declare a state block's reader ``quadrl_policy_READER(s, out)`` and its switch
    ``quadrl_policy_ENABLED_enabled()``; returns whether the build flies it."""
    read = getattr(lib, f"quadrl_policy_{reader}")
    read.argtypes, read.restype = [ctypes.c_void_p, ctypes.c_void_p], None
    switch = getattr(lib, f"quadrl_policy_{enabled}_enabled")
    switch.argtypes, switch.restype = [], ctypes.c_int
    return bool(switch())


class CPolicy:
    """ctypes binding of a compiled export, one ``quadrl_policy_state`` per vehicle."""

    def __init__(self, library: str | Path):
        lib = ctypes.CDLL(str(Path(library).resolve()))
        self.lib = lib
        ptr = ctypes.c_void_p
        for name, args in (("quadrl_policy_reset", [ptr]), ("quadrl_policy_act", [ptr, ptr, ptr]),
                           ("quadrl_policy_network", [ptr, ptr])):
            getattr(lib, name).argtypes = args
            getattr(lib, name).restype = None
        lib.quadrl_policy_state_bytes.restype = ctypes.c_int
        self.state_bytes = int(lib.quadrl_policy_state_bytes())
        self.has_target = hasattr(lib, "quadrl_policy_act_target")
        if self.has_target:
            lib.quadrl_policy_act_target.argtypes = [ptr, ptr, ctypes.c_float, ptr]
            lib.quadrl_policy_act_target.restype = None
        self.carries_integral = hasattr(lib, "quadrl_policy_position_integral")
        """The export has the position integral's code (it may be built without it)."""
        self.has_integral = False
        """The build flies the position integral (not -DQUADRL_POLICY_NO_INTEGRAL)."""
        self.dt_s: float | None = None
        """The control period the state is stepped with, as compiled (None: the network alone)."""
        if hasattr(lib, "quadrl_policy_dt_s"):
            lib.quadrl_policy_dt_s.argtypes = []
            lib.quadrl_policy_dt_s.restype = ctypes.c_double
            self.dt_s = float(lib.quadrl_policy_dt_s())
        if self.carries_integral:
            self.has_integral = _bind_state(lib, "position_integral", "integral")
        self.carries_allocation = hasattr(lib, "quadrl_policy_motor_allocation")
        """The export has the motor allocation's code (it may be built without it)."""
        self.has_allocation = False
        """The build re-scales the commands (not -DQUADRL_POLICY_NO_ALLOCATION)."""
        if self.carries_allocation:
            self.has_allocation = _bind_state(lib, "motor_allocation", "allocation")
        self.history: int | None = None
        """The adaptive controller's window (steps), None for the paper's controllers."""
        self.input_size = OBS_SIZE
        """Width of ``quadrl_policy_network``'s input."""
        if hasattr(lib, "quadrl_policy_history"):
            for name in ("quadrl_policy_history", "quadrl_policy_input_size"):
                getattr(lib, name).argtypes = []
                getattr(lib, name).restype = ctypes.c_int
            self.history = int(lib.quadrl_policy_history())
            self.input_size = int(lib.quadrl_policy_input_size())
            if self.history:
                lib.quadrl_policy_window.argtypes = [ptr, ptr]
                lib.quadrl_policy_window.restype = None
        self.reset(0)

    def reset(self, n: int) -> None:
        self.n = n
        self._states = ctypes.create_string_buffer(max(1, n) * self.state_bytes)
        base = ctypes.addressof(self._states)
        self._state_ptrs = [base + i * self.state_bytes for i in range(n)]
        for p in self._state_ptrs:
            self.lib.quadrl_policy_reset(p)

    def network(self, obs: np.ndarray) -> np.ndarray:
        """``quadrl_policy_network`` on each row of ``obs`` ``(N, input_size)`` (12, or the
        adaptive controller's full row)."""
        obs = np.ascontiguousarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.input_size:
            raise ValueError(f"network inputs of shape {obs.shape}; this export's network reads rows of {self.input_size}")
        out = np.empty((obs.shape[0], ACTION_SIZE), np.float32)
        o, a = obs.ctypes.data, out.ctypes.data
        for i in range(obs.shape[0]):
            self.lib.quadrl_policy_network(o + 4 * self.input_size * i, a + 4 * ACTION_SIZE * i)
        return out

    def integral(self) -> np.ndarray:
        """``(N, 3)`` float64: each vehicle's position integral after the last step."""
        if not self.carries_integral:
            raise ValueError("this export is the network alone: it keeps no position integral")
        out = np.empty((self.n, 3), np.float64)
        for i, s in enumerate(self._state_ptrs):
            self.lib.quadrl_policy_position_integral(s, out.ctypes.data + 24 * i)
        return out

    def allocation(self) -> np.ndarray:
        """``(N, 8)`` float64: each vehicle's motor allocation after the last step (``quadrl_policy_motor_allocation``,
        the layout of the ONNX export's allocation state: the estimates, then the averaged commands)."""
        if not self.carries_allocation:
            raise ValueError("this export keeps no motor allocation")
        out = np.empty((self.n, STATE_SIZE), np.float64)
        for i, s in enumerate(self._state_ptrs):
            self.lib.quadrl_policy_motor_allocation(s, out.ctypes.data + 8 * STATE_SIZE * i)
        return out

    def window(self) -> np.ndarray:
        """``(N, 16 K + 1)`` float32: each vehicle's window after the last step (``quadrl_policy_window``,
        the layout of the ONNX export's window state)."""
        if not self.history:
            raise ValueError("this export keeps no history window")
        size = window_size(self.history)
        out = np.empty((self.n, size), np.float32)
        for i, s in enumerate(self._state_ptrs):
            self.lib.quadrl_policy_window(s, out.ctypes.data + 4 * size * i)
        return out

    def act(self, obs: np.ndarray, target_yaw: np.ndarray | None = None) -> np.ndarray:
        """One step of every vehicle; ``target_yaw`` ``(N,)`` (rad) for a cascade export."""
        obs = np.ascontiguousarray(obs, dtype=np.float32)
        if obs.shape != (self.n, OBS_SIZE):
            raise ValueError(f"observations of shape {obs.shape} after reset({self.n}); expected ({self.n}, {OBS_SIZE})")
        out = np.empty((self.n, ACTION_SIZE), np.float32)
        o, a = obs.ctypes.data, out.ctypes.data
        if self.has_target and target_yaw is not None:
            yaw = np.asarray(target_yaw, dtype=np.float32).reshape(self.n)
            for i, s in enumerate(self._state_ptrs):
                self.lib.quadrl_policy_act_target(s, o + 4 * OBS_SIZE * i, float(yaw[i]), a + 4 * ACTION_SIZE * i)
        else:
            for i, s in enumerate(self._state_ptrs):
                self.lib.quadrl_policy_act(s, o + 4 * OBS_SIZE * i, a + 4 * ACTION_SIZE * i)
        return out


class CController:
    """A :class:`~quadrl.controllers.base.Controller` that flies a compiled C export (all of it
    runs in C: the position integral, the policy, the motor allocation where the file asks for one,
    and the cascade's velocity PID and its mixer)."""

    def __init__(self, library: str | Path, name: str = "exported (c)"):
        self.policy = CPolicy(library)
        self.name = name

    def reset(self, n: int, dt: float) -> None:
        compiled = self.policy.dt_s
        stepped = (self.policy.has_target or self.policy.has_integral or self.policy.history is not None
                   or self.policy.has_allocation)
        if stepped and not math.isclose(dt, compiled, rel_tol=1e-12):
            what = ("runs its velocity PID" if self.policy.has_target else
                    "steps its position integral" if self.policy.has_integral else
                    "reads its control period" if self.policy.history is not None else "steps its motor allocation")
            raise ValueError(f"the C export {what} at dt = {compiled} s ({1.0 / compiled:g} Hz); got dt = {dt} s "
                             "(compile with -DQUADRL_POLICY_DT_S=... for another rate)")
        self.policy.reset(n)

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        return self.policy.act(check_observations(obs, self.policy.n, self.name), targets.yaw)

"""The names the layers agree on (controllers, tasks, presets, vehicle sets, environments), as
plain constants that import nothing, so that ``import quadrl`` and ``quadrl --help`` stay instant:
the registries they mirror live in modules that import the simulator, numba or torch.

Each constant is checked against its registry in ``tests/test_cli.py``; a registry that gains a
name needs the same name here.
"""

ENV_IDS = ("quadrl/Waypoint-v0", "quadrl/PayloadCourse-v0")
"""Gymnasium ids (``quadrl.envs.ENV_IDS``)."""

ENV_ENTRY_POINTS = {
    "quadrl/Waypoint-v0": ("quadrl.envs.gym_envs:WaypointEnv", "quadrl.envs.gym_envs:WaypointVectorEnv"),
    "quadrl/PayloadCourse-v0": ("quadrl.envs.gym_envs:PayloadCourseEnv", "quadrl.envs.gym_envs:PayloadCourseVectorEnv"),
}
"""Single and vector entry points of each id, as ``quadrl.envs.register_envs`` registers them."""

TASKS = ("waypoint", "payload")
"""Experiments of ``quadrl evaluate`` (``quadrl.eval.protocol.TASKS``)."""

CONTROLLERS = ("adaptive", "cascade", "fixed", "fully-learned", "hover", "pose-pid", "raptor", "velocity-pid")
"""What ``quadrl.controllers.load`` builds (``quadrl.controllers.available()``, sorted)."""

PID_CONTROLLERS = ("pose-pid", "velocity-pid")
"""Controllers with a gains file, tuned by ``quadrl tune`` (``controllers.gains.CONTROLLER_KINDS``)."""

LEARNED_CONTROLLERS = ("fully-learned", "fixed", "cascade", "adaptive")
"""Controllers ``quadrl train`` trains (``quadrl.controllers.learned.LEARNED``)."""

REPORT_CONTROLLERS = ("fully-learned", "cascade", "pose-pid", "fixed", "adaptive")
"""What ``quadrl reproduce`` compares, in the paper's order (``quadrl.report.experiments.CONTROLLERS``)."""

SAC_PRESETS = ("adaptive", "fast", "paper", "quick")
"""SAC hyperparameter presets (``quadrl.rl.sac.PRESETS``, sorted)."""

BACKENDS = ("local", "ray")
"""Where training runs go (``quadrl.rl.runs.BACKENDS``)."""

VEHICLE_SETS = ("agile", "agile-payload", "agile-waypoint", "fixed", "payload-experiment", "training", "waypoint-experiment")
"""Vehicle distributions of SPEC 2 and SPEC 10 (``quadrl.sim.vehicle.DISTRIBUTIONS``, sorted)."""

EFFECTS = ("inertia_scale", "payload", "latency", "motor_delay", "rpm_max", "motor_fault", "wind", "noise")
"""Disturbance effects of SPEC 10 in their order of application (``quadrl.envs.effects.EFFECTS``)."""

STRESS_AXES = ("payload", "noise", "motor_delay", "latency", "wind", "gust", "motor_fault", "rpm_max", "inertia_scale")
"""Axes of ``quadrl stress`` (``quadrl.eval.stress.AXES``)."""

CONTROL_HZ = 40
"""Control rate of every experiment and of tuning [paper 4.1.2]; the most frames per second a
rendered flight can have."""

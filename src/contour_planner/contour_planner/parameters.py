"""Parameters of the planner node (``/planner`` in ``config/*.yaml``)."""
from __future__ import annotations

from contour_planner.contours import CONTOUR_NAMES, SIZE_PARAMETERS, Contour, make_contour

PLANNER_PARAMETERS = {
    "contour": dict(default="star", choices=CONTOUR_NAMES, description="contour of Table 1"),
    "sample_time": dict(default=0.001, range=(1e-5, 0.1), description="setpoint period Ts [s]"),
    "duration": dict(default=10.0, range=(1e-3, 1e5),
                     description="duration T of the contour; the end point is held after it [s]"),
    "ramp_time": dict(default=0.5, range=(1e-6, 1e3),
                      description="longest speed ramp T_r of a rest-to-rest group [s]"),
    **{size.name: dict(default=size.default, range=(1e-6, size.high),
                       description=size.description) for size in SIZE_PARAMETERS},
    "offset_x": dict(default=0.0, range=(-1.0, 1.0), description="shift of the contour in x [m]"),
    "offset_y": dict(default=0.0, range=(-1.0, 1.0), description="shift of the contour in y [m]"),
    "window": dict(default=200, range=(1, 100000),
                   description="setpoints streamed ahead of the newest stage tick [ticks]"),
    "lead_ticks": dict(default=0, range=(0, 10**9),
                       description="the contour starts this many ticks after the first stage "
                                   "tick the planner sees"),
}


def planner_contour(values: dict, name: str | None = None) -> Contour:
    """The contour that validated planner parameters describe (``name`` overrides it)."""
    return make_contour(
        name or values["contour"], values["duration"], values["ramp_time"],
        offset=(values["offset_x"], values["offset_y"]),
        **{size.name: values[size.name] for size in SIZE_PARAMETERS})

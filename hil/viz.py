"""What Foxglove's own panels show, in the schemas the Foxglove SDK ships (protobuf):
the events as ``foxglove.Log`` on ``/log`` (the Log panel, with levels), and the arm in
the 3D panel: ``foxglove.FrameTransforms`` on ``/tf`` (every link frame, by forward
kinematics of the measured q) and ``foxglove.SceneUpdate`` on ``/scene`` (the links as
a line through the joints; the reference pose as a ghost beside it).

The /events channel (JSON) stays the record that hil's own readers use; ``/log``
carries the same events for the app. The arm is drawn at most ``rate_hz`` times a
second of run time (10 by default: enough to follow the arm; a draw is a burst of
Python in the log's writer process, which a realtime run on 2 cores feels: see
docs/performance.md).
"""
from __future__ import annotations

import math

import numpy as np

#: event kind -> Log level name; a kind not named is Info
LEVELS = {"safety_stop": "Error", "controller_fault": "Error", "log_write_error": "Error", "log_overflow": "Error",
          "bus_error": "Warning", "soft_limit": "Warning", "singularity": "Warning", "fault_injected": "Warning"}
#: a planar arm's base (its plane x-y, gravity along -y) stood up in the app's z-up world
_STAND_UP = np.array([math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)])  # +90° about x: y -> z
_ARM_RGBA = (0.20, 0.45, 0.85, 1.0)
_GHOST_RGBA = (0.95, 0.55, 0.10, 0.35)


def _messages():
    import foxglove.messages as m  # the SDK: only a log with a 3D view or a Log panel needs it

    return m


def level_of(kind: str, message: str) -> str:
    """The Log level of an event: a stop that did not complete is an error."""
    if kind == "stop" and not message.startswith("completed"):
        return "Error"
    return LEVELS.get(kind, "Info")


def _timestamp(m, t_ns: int):
    return m.Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


class FoxgloveLog:
    """``foxglove.Log`` messages for events: :meth:`schema` and :meth:`encode`."""

    topic = "/log"

    def __init__(self):
        self._m = _messages()

    def schema(self) -> tuple[str, str, bytes]:
        """(name, encoding, data) of the SDK's schema."""
        s = self._m.Log.get_schema()
        return s.name, s.encoding, s.data

    def encode(self, t_ns: int, kind: str, message: str) -> bytes:
        m = self._m
        return m.Log(timestamp=_timestamp(m, t_ns), level=getattr(m.LogLevel, level_of(kind, message)),
                     message=f"{kind}: {message}", name="hil").encode()


def rotate(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v`` rotated by the unit quaternion (x, y, z, w)."""
    u, w = quat[:3], quat[3]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The quaternion product a b (x, y, z, w): rotate by b, then by a."""
    (ax, ay, az, aw), (bx, by, bz, bw) = a, b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def frame_positions(frames) -> dict[str, np.ndarray]:
    """Each frame's origin in the root frame's, from :meth:`arm_model.ArmModel.link_frames`."""
    pose = {frames[0][0]: (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))}
    for parent, child, xyz, quat in frames:
        p, r = pose[parent]
        pose[child] = (p + rotate(r, xyz), multiply(r, quat))
    return {name: p for name, (p, _) in pose.items()}


class ArmScene:
    """The arm for the 3D panel, drawn from ``model`` (an :class:`arm_model.ArmModel` with
    ``link_frames``). ``reference_space``: the trajectory's; a joint-space reference is
    drawn as the ghost arm, a task-space one as a ghost point at the tip's target.
    Built in the caller's process and sent to the log's writer (it pickles)."""

    TF, SCENE = "/tf", "/scene"

    def __init__(self, model, reference_space: str = "joint", rate_hz: float = 10.0):
        self.model, self.reference_space = model, reference_space
        self.period_s = 1.0 / rate_hz
        self._next_s = 0.0
        self._m = None

    @staticmethod
    def of(model, reference_space: str = "joint", rate_hz: float = 10.0) -> ArmScene | None:
        """A scene for ``model``, or None if it has no kinematics to draw."""
        try:
            model.link_frames(np.zeros(model.n))
        except NotImplementedError:
            return None
        return ArmScene(model, reference_space, rate_hz)

    def __getstate__(self):
        return {"model": self.model, "reference_space": self.reference_space, "period_s": self.period_s}

    def __setstate__(self, state):
        self.__dict__.update(state, _next_s=0.0, _m=None)

    def schemas(self) -> list[tuple[str, str, str, bytes]]:
        """(topic, schema name, encoding, data) of each channel, from the SDK."""
        m = self._messages()
        return [(topic, s.name, s.encoding, s.data) for topic, s in
                ((self.TF, m.FrameTransforms.get_schema()), (self.SCENE, m.SceneUpdate.get_schema()))]

    def _messages(self):
        if self._m is None:
            self._m = _messages()
        return self._m

    def due(self, t_s: float) -> bool:
        """Whether the tick at ``t_s`` is drawn (the first, then one per period of run time)."""
        if t_s + 1e-12 < self._next_s:
            return False
        self._next_s = t_s + self.period_s
        return True

    def _base(self):
        """The root of the arm's frames in the app's world (z up)."""
        planar_upright = self.model.planar and self.model.gravity_m_s2 > 0
        return _STAND_UP if planar_upright else np.array([0.0, 0.0, 0.0, 1.0])

    def draw(self, t_ns: int, q: np.ndarray, reference: np.ndarray | None) -> list[tuple[str, bytes]]:
        """(topic, message) to log at ``t_ns``: the frames and the scene for measured ``q``
        and ``reference`` (q_d, or the task-space target; None: no ghost)."""
        m = self._messages()
        stamp = _timestamp(m, t_ns)
        frames = [("world", "base", np.zeros(3), self._base())] + self.model.link_frames(q)
        tf = m.FrameTransforms(transforms=[
            m.FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                             translation=m.Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                             rotation=m.Quaternion(x=float(r[0]), y=float(r[1]), z=float(r[2]), w=float(r[3])))
            for parent, child, xyz, r in frames])
        entities = [self._line(m, stamp, "arm", frame_positions(frames[1:]), _ARM_RGBA)]
        if reference is not None and self.reference_space == "joint":
            entities.append(self._line(m, stamp, "reference", frame_positions(self.model.link_frames(reference)),
                                       _GHOST_RGBA))
        elif reference is not None and self.reference_space == "task":
            x = np.zeros(3)
            x[:len(reference)] = reference  # the task axes are the base's first ones
            entities.append(self._points(m, stamp, "reference", [x], _GHOST_RGBA, 0.03))
        return [(self.TF, tf.encode()), (self.SCENE, m.SceneUpdate(entities=entities).encode())]

    @staticmethod
    def _line(m, stamp, name: str, positions: dict[str, np.ndarray], rgba) -> object:
        """The links as a line strip through the frames' origins, a ball at each."""
        xs = list(positions.values())
        color = m.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
        line = m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, thickness=0.02, color=color,
                               points=[m.Point3(x=float(x[0]), y=float(x[1]), z=float(x[2])) for x in xs])
        return m.SceneEntity(timestamp=stamp, frame_id="base", id=name, lines=[line], frame_locked=True,
                             spheres=ArmScene._spheres(m, xs, color, 0.04))

    @staticmethod
    def _points(m, stamp, name: str, xs, rgba, size_m: float) -> object:
        color = m.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
        return m.SceneEntity(timestamp=stamp, frame_id="base", id=name, frame_locked=True,
                             spheres=ArmScene._spheres(m, xs, color, size_m))

    @staticmethod
    def _spheres(m, xs, color, size_m: float) -> list:
        return [m.SpherePrimitive(pose=m.Pose(position=m.Vector3(x=float(x[0]), y=float(x[1]), z=float(x[2])),
                                              orientation=m.Quaternion(w=1.0)),
                                  size=m.Vector3(x=size_m, y=size_m, z=size_m), color=color) for x in xs]

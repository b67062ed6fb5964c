"""Poses from ROS ``/tf`` and ``/tf_static``: the transform tree chained into one frame's pose.

ROS records most poses as ``tf2_msgs/TFMessage`` on ``/tf`` (moving frames) and
``/tf_static`` (fixed ones, latched). Each ``geometry_msgs/TransformStamped`` in them gives
the child frame in the parent frame: ``x_parent = R x_child + t``. The pose of frame
``CHILD`` in frame ``PARENT`` (``LogOptions.pose_frame``) is the product of the transforms
along the path of the tree between them (up from ``CHILD`` to the lowest common ancestor,
then down to ``PARENT``, inverting the transforms walked against their direction):

    T_a_c = T_a_b T_b_c,   R_a_c = R_a_b R_b_c,   t_a_c = R_a_b t_b_c + t_a_b.

- **Static edges** (any ``TFMessage`` topic whose name ends in ``tf_static``) are constant:
  the last transform logged for the edge.
- **Moving edges**: the chained pose is sampled at the times of the moving edge of the path
  with the most samples; the other moving edges are interpolated there like every pose
  (position linearly, rotation by spherical interpolation); where a time lies outside one
  of their spans, the sample has no pose (it is rejected and counted).
- Times: each transform's ``header.stamp`` (``time_source='receive'``: the bag's receive
  time of its message), nanoseconds.
- Frame ids are compared without a leading ``/`` (ROS 1 often writes ``/base_link``).

The child frame is taken as a body frame (REP 103: x forward, z up), the sensor looking
along its ``-z`` axis, like every pose of :mod:`fieldsense.io.logs`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from fieldsense._typing import Array
from fieldsense.errors import InputError

TF_TYPE = "tf2_msgs/msg/TFMessage"
Edge = tuple[str, str]
"""``(parent, child)`` frame ids."""


@dataclass
class _Samples:
    ticks: list[int] = field(default_factory=list)
    values: list[tuple[float, ...]] = field(default_factory=list)  # tx ty tz qw qx qy qz


@dataclass
class TfTree:
    """Transforms of a bag's ``TFMessage`` topics, by edge (static edges and moving ones)."""

    static: dict[Edge, tuple[float, ...]] = field(default_factory=dict)
    moving: dict[Edge, _Samples] = field(default_factory=dict)

    def add(self, msg: Any, received: int, static: bool, header: bool) -> None:
        """Add the transforms of one ``TFMessage`` received at ``received`` (ns)."""
        for tf in msg.transforms:
            edge = (_frame(tf.header.frame_id), _frame(tf.child_frame_id))
            t, q = tf.transform.translation, tf.transform.rotation
            value = (t.x, t.y, t.z, q.w, q.x, q.y, q.z)
            if static:
                self.static[edge] = value
                continue
            stamp = tf.header.stamp
            tick = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec) if header else received
            samples = self.moving.setdefault(edge, _Samples())
            samples.ticks.append(tick)
            samples.values.append(value)

    def parents(self) -> dict[str, str]:
        """Each child frame's parent."""
        return {c: p for p, c in [*self.static, *self.moving]}


def _frame(frame_id: str) -> str:
    return str(frame_id).lstrip("/")


def is_static_topic(topic: str) -> bool:
    """Whether a ``TFMessage`` topic holds static transforms (its name ends in ``tf_static``)."""
    return topic.rstrip("/").endswith("tf_static")


def path_between(where: Path, tree: TfTree, parent: str, child: str) -> list[tuple[Edge, bool]]:
    """Edges from ``parent`` down to ``child``, each with ``True`` when walked inverted.

    Raises
    ------
    InputError
        When a frame is not in the tree or the two are not connected, listing the frames.
    """
    up = tree.parents()
    frames = sorted({*up, *up.values()})
    for name in (parent, child):
        if name not in frames:
            raise InputError(
                f"{where}: no frame {name!r} in /tf or /tf_static; frames: "
                f"{', '.join(frames) or 'none'} (option --pose-frame PARENT:CHILD)"
            )
    chain_child, chain_parent = _ancestry(up, child), _ancestry(up, parent)
    common = next((f for f in chain_child if f in chain_parent), None)
    if common is None:
        raise InputError(
            f"{where}: frames {parent!r} and {child!r} are in separate /tf trees "
            f"(roots {chain_parent[-1]!r} and {chain_child[-1]!r}); option --pose-frame"
        )
    down = chain_child[: chain_child.index(common)]  # child ... (below common)
    back = chain_parent[: chain_parent.index(common)]  # parent ... (below common)
    edges = [((up[f], f), True) for f in back]  # parent -> common, walked inverted
    edges += [((up[f], f), False) for f in reversed(down)]  # common -> child
    return edges


def _ancestry(up: dict[str, str], frame: str) -> list[str]:
    """``frame``, its parent, ... up to the root (a cycle is cut where it closes)."""
    out = [frame]
    while out[-1] in up and up[out[-1]] not in out:
        out.append(up[out[-1]])
    return out


def chained_pose(
    where: Path, tree: TfTree, frames: tuple[str, str]
) -> tuple[NDArray[np.int64], Array, Array]:
    """Ticks (ns), positions ``(m, 3)`` m and quaternions ``(m, 4)`` ``w, x, y, z`` of frame
    ``frames[1]`` in ``frames[0]`` (module docstring); samples without a pose are NaN."""
    parent, child = frames
    edges = path_between(where, tree, parent, child)
    moving = [e for e, _ in edges if e not in tree.static]
    if not moving:
        raise InputError(
            f"{where}: the path from {parent!r} to {child!r} has only static transforms, so "
            "no moving pose; name a frame that moves in /tf (option --pose-frame)"
        )
    lead = max(moving, key=lambda e: len(tree.moving[e].ticks))
    ticks = np.asarray(tree.moving[lead].ticks, dtype=np.int64)
    order = np.argsort(ticks, kind="stable")
    ticks = ticks[order]
    rotation = Rotation.identity(ticks.size)
    position = np.zeros((ticks.size, 3))
    ok = np.ones(ticks.size, dtype=bool)
    for edge, inverted in edges:
        r, t, inside = _edge_at(tree, edge, ticks)
        ok &= inside
        if inverted:
            r = r.inv()
            t = -r.apply(t)
        position = rotation.apply(t) + position
        rotation = rotation * r
    quat = np.asarray(rotation.as_quat())[:, [3, 0, 1, 2]]
    position[~ok] = np.nan
    quat[~ok] = np.nan
    return ticks, position, quat


def _edge_at(tree: TfTree, edge: Edge, ticks: NDArray[np.int64]) -> tuple[Rotation, Array, Any]:
    """Rotation, translation and validity of ``edge`` at ``ticks``."""
    if edge in tree.static:
        v = np.asarray(tree.static[edge], dtype=float)
        return _rotations([v[3:]] * ticks.size), np.tile(v[:3], (ticks.size, 1)), True
    samples = tree.moving[edge]
    ts = np.asarray(samples.ticks, dtype=np.int64)
    vs = np.asarray(samples.values, dtype=float)
    order = np.argsort(ts, kind="stable")
    ts, vs = ts[order], vs[order]
    first = np.ones(ts.size, dtype=bool)
    first[1:] = ts[1:] != ts[:-1]
    ts, vs = ts[first], vs[first]
    inside = (ticks >= ts[0]) & (ticks <= ts[-1])
    at = np.clip(ticks, ts[0], ts[-1])
    x = (at - ts[0]).astype(float)
    xs = (ts - ts[0]).astype(float)
    translation = np.column_stack([np.interp(x, xs, vs[:, j]) for j in range(3)])
    if ts.size == 1:
        return _rotations([vs[0, 3:]] * ticks.size), translation, inside
    return Slerp(xs, _rotations(vs[:, 3:]))(x), translation, inside


def _rotations(wxyz: Iterable[Any]) -> Rotation:
    q = np.asarray(list(wxyz), dtype=float).reshape(-1, 4)
    return Rotation.from_quat(q[:, [1, 2, 3, 0]])

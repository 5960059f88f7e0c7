"""What a human does in the simulated cell: put objects out in clutter, shuffle them, clear the table.

Objects are released just above free spots of the table, upright or on their
side with a random heading, and physics lets them fall and settle: contacts,
friction and toppling decide the final clutter, not the placement code. A spot
is free when the object's footprint (the convex hull of its rotated mesh,
projected on the table, grown by ``gap``) overlaps no other footprint and the
released body is clear of every other body (an exact PyBullet distance query),
so nothing starts interpenetrating.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pybullet as p
from shapely.geometry import MultiPoint, Polygon, box

from selfpose.geometry import make_transform
from selfpose.interfaces import Workspace
from selfpose.objects.model import ObjectModel
from selfpose.rotations import axis_angle
from selfpose.world.config import WorldConfig
from selfpose.world.errors import UnknownObject, WorkspaceFull, WorldError
from selfpose.world.scene import Scene

#: Footprints can fill at most this fraction of the placement area (random packing rarely does better).
MAX_FILL = 0.6
_STAGING_X = 50.0  # where objects wait, far off the table, while being rearranged


class SimWorkspace(Workspace):
    """The human beside the simulated Panda, behind the :class:`~selfpose.interfaces.Workspace` interface."""

    def __init__(self, scene: Scene, catalog, config: WorldConfig):
        self._scene = scene
        self._catalog = catalog
        self._cfg = config.workspace
        self._table = config.table
        self._rng = config.rng("layout")
        self._hulls: dict[str, np.ndarray] = {}
        self._footprints: dict[int, Polygon] = {}

    # -- interface -------------------------------------------------------------------------
    @property
    def centre(self) -> np.ndarray:
        return np.array([self._cfg.centre[0], self._cfg.centre[1], 0.0])

    @property
    def half_extent(self) -> np.ndarray:
        return np.array(self._cfg.half_extent, dtype=np.float64)

    def names(self) -> list[str]:
        return [o.name for _, o in sorted(self._scene.objects.items())]

    def present(self, names: Sequence[str] | None = None, count: int | None = None,
                seed: int | None = None) -> list[str]:
        rng = np.random.default_rng(seed) if seed is not None else self._rng
        if (names is None) == (count is None):
            raise WorldError("present() needs either the object names or a count")
        known = list(self._catalog.names())
        if names is None:
            if int(count) < 1:
                raise WorldError(f"object count must be at least 1, got {count}")
            count = int(count)
            pick = rng.choice(len(known), size=count, replace=count > len(known))
            names = [known[i] for i in pick]
        names = list(names)
        if not names:
            raise WorldError("present() got an empty list of object names")
        unknown = [n for n in names if n not in self._catalog]
        if unknown:
            raise UnknownObject(f"unknown object {unknown[0]!r}; known: {', '.join(known)}")
        models = [self._model(n) for n in names]
        self._check_capacity(models)
        placed: list[int] = []
        try:
            # big objects first: they are the hardest to fit
            order = np.argsort([-self._min_area(m) for m in models], kind="stable")
            ids: dict[int, int] = {}
            for k in order:
                ids[k] = self._place_free(names[k], models[k], rng)
                placed.append(ids[k])
            self._settle()
        except BaseException:
            for i in placed:
                self._footprints.pop(i, None)
                self._scene.remove(i)
                self._scene.removed.pop(i, None)
            raise
        return names

    def rearrange(self, seed: int | None = None) -> None:
        rng = np.random.default_rng(seed) if seed is not None else self._rng
        objs = sorted(self._scene.objects.items())
        before = {i: self._scene.object_pose(i) for i, _ in objs}
        old_prints = dict(self._footprints)
        self._footprints.clear()
        for k, (i, _) in enumerate(objs):
            self._scene.set_object_pose(i, make_transform(np.eye(3), [_STAGING_X + k, 0.0, 1.0]))
        try:
            for i, o in sorted(objs, key=lambda io: -self._min_area(io[1].model)):
                self._place_free(o.name, o.model, rng, instance_id=i)
        except WorkspaceFull:
            for i, T in before.items():
                self._scene.set_object_pose(i, T)
            self._footprints = old_prints
            raise
        self._settle()

    def clear(self) -> None:
        for i in list(self._scene.objects):
            self._scene.remove(i)
        self._footprints.clear()

    # -- simulation-only helpers (a person placing something exactly) -----------------------
    def place(self, name: str, T_base_obj: np.ndarray, settle: bool = True) -> int:
        """Put object ``name`` at pose ``T_base_obj`` (4, 4) and return its instance id (tests, benchmarks)."""
        if name not in self._catalog:
            raise UnknownObject(f"unknown object {name!r}; known: {', '.join(self._catalog.names())}")
        obj = self._scene.spawn(name, self._model(name), T_base_obj)
        if settle:
            self._settle()
        else:
            self._update_footprints()
        return obj.instance_id

    def remove(self, instance_id: int) -> None:
        """Take one object off the table."""
        if instance_id not in self._scene.objects:
            raise WorldError(f"no object instance {instance_id} on the table")
        self._footprints.pop(instance_id, None)
        self._scene.remove(instance_id)

    # -- internals -------------------------------------------------------------------------
    def _model(self, name: str) -> ObjectModel:
        try:
            return self._catalog.get(name)
        except Exception as e:  # the catalog's own errors are one line as well
            raise UnknownObject(f"cannot load object {name!r}: {e}") from e

    def _hull(self, model: ObjectModel) -> np.ndarray:
        """Vertices (N, 3) of the model's convex hull, object frame (cached per model)."""
        key = model.content_hash
        if key not in self._hulls:
            self._hulls[key] = model.hull_vertices()
        return self._hulls[key]

    def _min_area(self, model: ObjectModel) -> float:
        e = np.sort(model.extents)
        return float(e[0] * e[1])

    def _region(self) -> Polygon:
        (cx, cy), (hx, hy) = self._cfg.centre, self._cfg.half_extent
        return box(cx - hx, cy - hy, cx + hx, cy + hy)

    def _table_area(self) -> Polygon:
        t = self._table
        m = 0.03
        return box(t.x_min + 0.15, -t.size[1] / 2 + m, t.x_min + t.size[0] - m, t.size[1] / 2 - m)

    def _check_capacity(self, models: list[ObjectModel]) -> None:
        region = self._region()
        used = sum(fp.intersection(region).area for fp in self._footprints.values())
        need = sum(self._min_area(m) for m in models)
        # a footprint may hang out of the region by up to half its size: count the grown area
        grown = region.buffer(0.5 * float(np.mean([np.sort(m.extents)[1] for m in models])), join_style=2)
        if used + need > MAX_FILL * grown.area:
            n_fit = 0
            total = used
            for a in sorted(self._min_area(m) for m in models):
                if total + a > MAX_FILL * grown.area:
                    break
                total += a
                n_fit += 1
            raise WorkspaceFull(
                f"{len(models)} objects do not fit on the {2 * self._cfg.half_extent[0]:.2f} x "
                f"{2 * self._cfg.half_extent[1]:.2f} m workspace"
                + (f" beside the {len(self._footprints)} already there" if self._footprints else "")
                + f"; about {n_fit} of them would")

    def _random_rotation(self, rng: np.random.Generator) -> np.ndarray:
        R = np.eye(3)
        if rng.random() < self._cfg.lying_probability:
            axis = (1.0, 0.0, 0.0) if rng.random() < 0.5 else (0.0, 1.0, 0.0)
            R = axis_angle(axis, np.pi / 2 * (1 if rng.random() < 0.5 else -1))
        return axis_angle((0, 0, 1), rng.uniform(-np.pi, np.pi)) @ R

    def _place_free(self, name: str, model: ObjectModel, rng: np.random.Generator,
                    instance_id: int | None = None) -> int:
        """Release one object above a free spot; returns its instance id. Raises WorkspaceFull."""
        hull = self._hull(model)
        region, table = self._region(), self._table_area()
        (cx, cy), (hx, hy) = self._cfg.centre, self._cfg.half_extent
        for _ in range(self._cfg.placement_tries):
            R = self._random_rotation(rng)
            v = hull @ R.T
            xy = np.array([rng.uniform(cx - hx, cx + hx), rng.uniform(cy - hy, cy + hy)])
            centre_xy = 0.5 * (v[:, :2].min(0) + v[:, :2].max(0))
            t = np.array([*(xy - centre_xy), self._cfg.drop_height - v[:, 2].min()])
            fp = MultiPoint((v[:, :2] + t[:2]).tolist()).convex_hull.buffer(self._cfg.gap / 2)
            if not table.contains(fp) or not region.intersects(fp):
                continue
            if any(fp.intersects(o) for o in self._footprints.values()):
                continue
            T = make_transform(R, t)
            if instance_id is None:
                obj = self._scene.spawn(name, model, T)
                iid = obj.instance_id
            else:
                iid = instance_id
                self._scene.set_object_pose(iid, T)
            if self._clear(iid):
                self._footprints[iid] = fp
                return iid
            if instance_id is None:
                self._scene.remove(iid)
                self._scene.removed.pop(iid, None)
            else:
                self._scene.set_object_pose(iid, make_transform(np.eye(3), [_STAGING_X - 5, 0.0, 1.0]))
        raise WorkspaceFull(f"found no free spot for {name!r} on the workspace after "
                            f"{self._cfg.placement_tries} tries; clear the table or put out fewer objects")

    def _clear(self, instance_id: int) -> bool:
        """True when the object's body is at least ``gap/2`` from the robot and every other object."""
        c = self._scene.client
        body = self._scene.objects[instance_id].body
        others = [self._scene.robot] + [o.body for i, o in self._scene.objects.items() if i != instance_id]
        for other in others:
            if p.getClosestPoints(body, other, self._cfg.gap / 2, physicsClientId=c):
                return False
        return True

    def _settle(self) -> None:
        """Step physics until every object rests (or ``settle_time`` passed)."""
        dt = self._scene.config.physics.time_step
        max_steps = int(self._cfg.settle_time / dt)
        # fall first: nothing rests while in the air
        self._scene.step(min(max_steps, int(0.15 / dt)))
        for _ in range(0, max_steps, 12):
            self._scene.step(12)
            speeds = [self._scene.object_speed(i) for i in self._scene.objects]
            if all(v < self._cfg.settle_speed and w < 10 * self._cfg.settle_speed for v, w in speeds):
                break
        self._update_footprints()

    def _update_footprints(self) -> None:
        """Footprints of where the objects now are (after settling they have moved)."""
        self._footprints = {}
        for i, o in self._scene.objects.items():
            T = self._scene.object_pose(i)
            v = self._hull(o.model) @ T[:3, :3].T + T[:3, 3]
            self._footprints[i] = MultiPoint(v[:, :2].tolist()).convex_hull.buffer(self._cfg.gap / 2)

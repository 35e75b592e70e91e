"""An independent collision checker: yourdfpy's FK and its parse of the URDF's primitives, coal's distances.

Nothing here uses tinode's collision code: the benchmarks and the tests judge
tinode's answers by it. Links fixed together count as one body, and the pairs
to check are given by link name (from tinode's model or from the rule).
"""

from __future__ import annotations

import io
import logging

import numpy as np


def _coal_shape(geometry):
    """The coal shape of a yourdfpy geometry, None for a mesh (not checked)."""
    import coal

    if geometry.sphere is not None:
        return coal.Sphere(float(geometry.sphere.radius))
    if geometry.box is not None:
        return coal.Box(*[float(v) for v in geometry.box.size])
    if geometry.cylinder is not None:
        return coal.Cylinder(float(geometry.cylinder.radius), float(geometry.cylinder.length))
    return None


class Checker:
    """Signed distances of a URDF's primitive collision geometry, by yourdfpy and coal.

    Args:
        urdf_text: the URDF document; base: the frame configurations are posed in.
        joint_names: the columns of the configurations given (other joints stay at 0).
        scene: optional list of (coal shape, 4x4 pose in the base frame) obstacles.
    """

    def __init__(self, urdf_text: str, joint_names, base: str, scene=()):
        import yourdfpy

        logging.getLogger("yourdfpy").setLevel(logging.ERROR)
        self.urdf = yourdfpy.URDF.load(io.BytesIO(urdf_text.encode("utf-8")), build_scene_graph=True,
                                       build_collision_scene_graph=False, load_meshes=False,
                                       load_collision_meshes=False)
        self.joint_names, self.base = list(joint_names), base
        self.shapes = {}
        for link in self.urdf.robot.links:
            found = [(_coal_shape(c.geometry), np.eye(4) if c.origin is None else np.asarray(c.origin))
                     for c in link.collisions]
            found = [f for f in found if f[0] is not None]
            if found:
                self.shapes[link.name] = found
        self.scene = list(scene)

    def _poses(self, q) -> dict:
        self.urdf.update_cfg(dict(zip(self.joint_names, q)))
        return {link: self.urdf.get_transform(frame_to=link, frame_from=self.base) for link in self.shapes}

    @staticmethod
    def _distance(sa, Ta, sb, Tb) -> float:
        """Signed distance [m]: coal's distance apart, -(a penetration estimate) in contact."""
        import coal

        ta, tb = coal.Transform3s(Ta[:3, :3], Ta[:3, 3]), coal.Transform3s(Tb[:3, :3], Tb[:3, 3])
        creq, cres = coal.CollisionRequest(), coal.CollisionResult()
        if coal.collide(sa, ta, sb, tb, creq, cres):
            dreq, dres = coal.DistanceRequest(), coal.DistanceResult()
            dreq.enable_signed_distance = True
            coal.distance(sa, ta, sb, tb, dreq, dres)
            return min(float(dres.min_distance), 0.0)
        dreq, dres = coal.DistanceRequest(), coal.DistanceResult()
        coal.distance(sa, ta, sb, tb, dreq, dres)
        return float(dres.min_distance)

    def pair_distances(self, q, pairs) -> np.ndarray:
        """(N, P) signed distance [m] between link pairs (names) over their primitives, for (N, dof) q."""
        q = np.atleast_2d(q)
        out = np.empty((len(q), len(pairs)))
        for i, row in enumerate(q):
            poses = self._poses(row)
            for c, (a, b) in enumerate(pairs):
                out[i, c] = min(self._distance(sa, poses[a] @ Ta, sb, poses[b] @ Tb)
                                for sa, Ta in self.shapes[a] for sb, Tb in self.shapes[b])
        return out

    def scene_distances(self, q, pairs) -> np.ndarray:
        """(N,) smallest signed distance [m] over (link name, obstacle index) pairs, for (N, dof) q."""
        q = np.atleast_2d(q)
        out = np.full(len(q), np.inf)
        for i, row in enumerate(q):
            poses = self._poses(row)
            for link, k in pairs:
                sb, Tb = self.scene[k]
                for sa, Ta in self.shapes[link]:
                    out[i] = min(out[i], self._distance(sa, poses[link] @ Ta, sb, Tb))
        return out

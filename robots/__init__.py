"""Built-in robots: URDFs written for tinode from published kinematic parameters.

Each entry names its URDF, base link and end effectors, and the trained model
shipped beside it (``<name>.tinode``) when there is one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class BuiltinRobot:
    name: str
    urdf: str
    base: str | None
    ee: tuple[str, ...]
    description: str

    @property
    def urdf_path(self) -> Path:
        return HERE / self.urdf

    @property
    def model_path(self) -> Path | None:
        """The shipped model file, or None when this robot has none."""
        path = HERE / f"{self.name}.tinode"
        return path if path.is_file() else None


_BUILTINS = {
    r.name: r for r in [
        BuiltinRobot("panda", "panda.urdf", "panda_link0", ("panda_hand",),
                     "Franka Emika Panda arm, 7 revolute joints, hand flange"),
        BuiltinRobot("tocabi", "tocabi.urdf", "Pelvis_Link", ("L_Wrist2_Link", "R_Wrist2_Link"),
                     "TOCABI humanoid upper body (SNU DYROS): 3 waist joints, two 8-joint arms"),
        BuiltinRobot("planar3", "planar3.urdf", "base_link", ("tool",),
                     "3-joint planar arm for quick tests and demos"),
    ]
}


def names() -> list[str]:
    """Names of the built-in robots."""
    return list(_BUILTINS)


def builtin(name: str) -> BuiltinRobot | None:
    """The built-in robot called ``name``, or None."""
    return _BUILTINS.get(name)

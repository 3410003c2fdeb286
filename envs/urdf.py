"""A small writer for procedural URDFs made of boxes and cylinders (no external meshes)."""

from __future__ import annotations

import hashlib
from pathlib import Path

from envs.cache import cache_dir
from envs.files import atomic_write_text


def _v(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


class UrdfBuilder:
    """Collects links (each a list of primitive shapes) and joints, and writes them as one URDF."""

    def __init__(self, name: str):
        self.name = name
        self._parts: list[str] = []

    def link(self, name: str, shapes, mass: float = 0.0, inertia=(1e-3, 1e-3, 1e-3), visual_only=()) -> None:
        """``shapes``: (kind, center, size, rgba); kind "box" (size = full extents) or "cylinder" (radius, length).

        Shapes whose index is in ``visual_only`` get no collision geometry.
        """
        body = [f'<link name="{name}"><inertial><origin xyz="0 0 0"/><mass value="{mass}"/>'
                f'<inertia ixx="{inertia[0]}" ixy="0" ixz="0" iyy="{inertia[1]}" iyz="0" izz="{inertia[2]}"/>'
                '</inertial>']
        for i, (kind, center, size, rgba) in enumerate(shapes):
            geometry = (f'<box size="{_v(size)}"/>' if kind == "box"
                        else f'<cylinder radius="{size[0]}" length="{size[1]}"/>')
            origin = f'<origin xyz="{_v(center)}" rpy="0 0 0"/>'
            body.append(f'<visual>{origin}<geometry>{geometry}</geometry>'
                        f'<material name="{name}_{i}"><color rgba="{_v(rgba)}"/></material></visual>')
            if i not in visual_only:
                body.append(f"<collision>{origin}<geometry>{geometry}</geometry></collision>")
        body.append("</link>")
        self._parts.append("".join(body))

    def joint(self, name: str, kind: str, parent: str, child: str, xyz, axis=(1, 0, 0), limits=None, rpy=(0, 0, 0)):
        limit = ""
        if limits is not None:
            limit = f'<limit lower="{limits[0]}" upper="{limits[1]}" effort="100" velocity="1"/>'
        self._parts.append(
            f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/><axis xyz="{_v(axis)}"/>{limit}</joint>'
        )

    def text(self) -> str:
        return f'<?xml version="1.0"?>\n<robot name="{self.name}">\n' + "\n".join(self._parts) + "\n</robot>\n"

    def write(self, folder: str = "scenes") -> Path:
        return write_cached_urdf(self.text(), self.name, folder)


def write_cached_urdf(text: str, name: str, folder: str) -> Path:
    """Write a URDF once per content (named by its hash) into the cache; safe when several processes race."""
    path = cache_dir(folder) / f"{name}_{hashlib.sha1(text.encode()).hexdigest()[:12]}.urdf"
    if not path.exists():
        atomic_write_text(path, text)
    return path

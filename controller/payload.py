"""Nominal payload below the F/T sensor, summed from the URDF's inertial elements.

Pinocchio merges fixed links into the last moving joint's body, which hides what hangs below
the sensor, so the URDF is walked here (xml.etree; a few lines, no library needed for it).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin

from .errors import ConfigError


def _origin(elem) -> pin.SE3:
    o = elem.find("origin") if elem is not None else None
    if o is None:
        return pin.SE3.Identity()
    xyz = np.array([float(v) for v in o.get("xyz", "0 0 0").split()])
    rpy = [float(v) for v in o.get("rpy", "0 0 0").split()]
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), xyz)


def _attr(elem: ET.Element, tag: str, key: str, where: str) -> str:
    """elem/<tag key=...>, or a ConfigError naming what is missing."""
    child = elem.find(tag)
    value = None if child is None else child.get(key)
    if value is None:
        raise ConfigError(f"{where}: <{tag} {key}=...> missing in the URDF")
    return value


def nominal_payload(urdf_path: str | Path, sensor_link: str) -> tuple[float, np.ndarray]:
    """Mass [kg] and centre of mass [m, in the sensor link's frame] of everything rigidly
    attached below `sensor_link` (the link itself excluded: its inertial is the sensor body)."""
    root = ET.parse(urdf_path).getroot()
    links = {str(link.get("name")): link for link in root.findall("link")}
    if sensor_link not in links:
        raise ConfigError(
            f"link '{sensor_link}' not found in {urdf_path}; links are: {', '.join(links)}"
        )
    children: dict[str, list] = {}
    for joint in root.findall("joint"):
        parent = _attr(joint, "parent", "link", f"joint '{joint.get('name')}'")
        children.setdefault(parent, []).append(joint)
    mass, moment = 0.0, np.zeros(3)
    stack = [(sensor_link, pin.SE3.Identity())]
    while stack:
        name, sMl = stack.pop()
        for joint in children.get(name, []):
            if joint.get("type") != "fixed":
                raise ConfigError(
                    f"joint '{joint.get('name')}' below the sensor is '{joint.get('type')}'; "
                    "only fixed joints may hang below the F/T sensor"
                )
            child = _attr(joint, "child", "link", f"joint '{joint.get('name')}'")
            sMc = sMl * _origin(joint)
            inertial = links[child].find("inertial")
            if inertial is not None and inertial.find("mass") is not None:
                m = float(_attr(inertial, "mass", "value", f"link '{child}'"))
                mass += m
                moment += m * (sMc * _origin(inertial)).translation
            stack.append((child, sMc))
    if mass <= 0:
        raise ConfigError(f"no mass below link '{sensor_link}' in {urdf_path}")
    return mass, moment / mass

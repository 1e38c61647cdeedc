"""Random serial arms as URDF text: for testing that the defaults serve arms no one has tuned for.

:func:`random_arm_urdf` draws a chain of revolute (some continuous) joints with random axes,
link lengths and masses, seeded, with effort and speed limits sized from the links it carries.
"""

from __future__ import annotations

import numpy as np

__all__ = ["random_arm_urdf"]


def random_arm_urdf(seed: int, n_joints: int | None = None) -> str:
    """A seeded random serial arm of 3 to 7 joints (or ``n_joints``), as URDF text.

    Links of 0.08–0.4 m, along a direction drawn among x, y and z, with masses of 0.2–3 kg
    (lighter towards the tip); joint axes are drawn among x, y and z, about one joint in five is
    continuous, the others get ±2.6 to ±3.1 rad; the first joint turns about z. The tool is a
    frame ``tool`` at the last link's end.
    """
    rng = np.random.default_rng(seed)
    n = int(n_joints or rng.integers(3, 8))
    axes = ["0 0 1"] + [rng.choice(["1 0 0", "0 1 0", "0 0 1"]) for _ in range(n - 1)]
    lines = ['<?xml version="1.0"?>', f'<robot name="random_arm_{seed}">', '  <link name="base"/>']
    parent = "base"
    offset = "0 0 0.1"
    directions = {"x": "{:.4f} 0 0", "y": "0 {:.4f} 0", "z": "0 0 {:.4f}"}
    for k in range(n):
        length = float(rng.uniform(0.08, 0.4)) * (1.0 if k < n - 1 else 0.5)
        along = directions[str(rng.choice(["x", "y", "z"]))]
        mass = float(rng.uniform(0.2, 3.0)) * (0.85**k)
        inertia = mass * length**2 / 12 + 1e-4
        link = f"link{k + 1}"
        lines += [
            f'  <link name="{link}">',
            "    <inertial>",
            f'      <origin xyz="{along.format(length / 2)}"/>',
            f'      <mass value="{mass:.4f}"/>',
            f'      <inertia ixx="{inertia:.6f}" iyy="{inertia:.6f}" izz="{1e-3 + mass * 0.002:.6f}" '
            'ixy="0" ixz="0" iyz="0"/>',
            "    </inertial>",
            "  </link>",
        ]
        continuous = k > 0 and rng.random() < 0.2
        kind = "continuous" if continuous else "revolute"
        lines.append(f'  <joint name="joint{k + 1}" type="{kind}">')
        lines += [f'    <parent link="{parent}"/>', f'    <child link="{link}"/>']
        lines += [f'    <origin xyz="{offset}"/>', f'    <axis xyz="{axes[k]}"/>']
        effort = 20.0 + 60.0 * (n - k)
        if continuous:
            lines.append(f'    <limit effort="{effort:.1f}" velocity="3.0"/>')
        else:
            bound = float(rng.uniform(2.6, 3.1))
            lines.append(f'    <limit lower="{-bound:.3f}" upper="{bound:.3f}" effort="{effort:.1f}" velocity="3.0"/>')
        lines.append("  </joint>")
        parent = link
        offset = along.format(length)
    lines += [
        '  <link name="tool"/>',
        '  <joint name="tool_joint" type="fixed">',
        f'    <parent link="{parent}"/>',
        '    <child link="tool"/>',
        f'    <origin xyz="{offset}"/>',
        "  </joint>",
        "</robot>",
    ]
    return "\n".join(lines) + "\n"

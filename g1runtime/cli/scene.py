"""`g1scene`: write the seated chair scene for another simulator (today: Unitree's unitree_mujoco).

    g1scene --unitree-mujoco ~/src/unitree_mujoco

writes `unitree_robots/g1/scene_29dof_seated.xml` beside unitree_mujoco's own `g1_29dof.xml`: their
G1 on the mirror's chair (five casters, swivel seat, backrest), starting seated
(g1runtime.sim.unitree_scene). Then set, in `simulate_python/config.py`, the lines it prints.
Exit status: 0 written, 2 when the directory is not a unitree_mujoco checkout.
"""

from __future__ import annotations

import sys
from pathlib import Path

from g1runtime.commandline.options import EXIT_OK, EXIT_USAGE, CliParser

CONFIG_LINES = (
    'ROBOT = "g1"',
    'ROBOT_SCENE = "../unitree_robots/g1/scene_29dof_seated.xml"',
    "DOMAIN_ID = 1",
    'INTERFACE = "lo"',
    "USE_JOYSTICK = 0",
)
"""What simulate_python/config.py needs for g1run (`--robot-profile unitree_mujoco --domain 1 --iface lo`)."""


def main(argv: list[str] | None = None) -> int:
    p = CliParser("g1scene", __doc__)
    p.add_argument(
        "--unitree-mujoco",
        type=Path,
        required=True,
        metavar="DIR",
        help="a unitree_mujoco checkout (or its unitree_robots/g1 directory)",
    )
    args = p.parse_args(argv)
    from g1runtime.sim.unitree_scene import SceneError, write_seated_scene

    try:
        path = write_seated_scene(args.unitree_mujoco.expanduser())
    except SceneError as exc:
        print(f"g1scene: error: --unitree-mujoco: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"wrote {path}\nin {path.parents[2] / 'simulate_python' / 'config.py'} set:")
    for line in CONFIG_LINES:
        print(f"    {line}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())

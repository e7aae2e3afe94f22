"""Write JIMI's model files: ``python -m backend.robot.export [directory]``.

The files in ``sim/models`` are generated, never edited by hand; a test regenerates them and
fails when the committed ones differ. Per model ``<name>``: ``<name>.xml`` (the robot, MJCF),
``<name>_scene.xml`` (floor and light around it) and ``<name>.urdf``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from backend.robot.description import Variant, jimi_description
from backend.robot.mjcf import robot_mjcf, scene_mjcf
from backend.robot.scenario import Mount, Scenario
from backend.robot.urdf import robot_urdf

#: Default output: the simulator's model folder of this checkout.
DEFAULT_DIR = Path(__file__).resolve().parents[2] / "sim" / "models"


def generated_models() -> dict[str, str]:
    """File name -> text of every exported model (jimi, boom, stand, jimi_autonomous)."""
    minimal = jimi_description()
    autonomous = jimi_description(Variant.AUTONOMOUS)
    files: dict[str, str] = {}
    for desc, scenario in (
        (minimal, Scenario(Mount.FREE)),
        (minimal, Scenario(Mount.BOOM)),
        (minimal, Scenario(Mount.STAND)),
        (autonomous, Scenario(Mount.FREE)),
    ):
        name = scenario.model_name(desc)
        files[f"{name}.xml"] = robot_mjcf(desc, scenario)
        files[f"{name}_scene.xml"] = scene_mjcf(f"{name}.xml", name)
        files[f"{name}.urdf"] = robot_urdf(desc, scenario)
    return files


def export_models(directory: Path) -> tuple[Path, ...]:
    """Write every generated model file into ``directory``; returns the paths written."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in generated_models().items():
        path = directory / name
        path.write_text(text, encoding="utf-8")
        written.append(path)
    return tuple(written)


def main(argv: list[str] | None = None) -> None:
    """Export to the directory given (default ``sim/models``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", nargs="?", type=Path, default=DEFAULT_DIR)
    args = parser.parse_args(argv)
    for path in export_models(args.directory):
        print(path.name)


if __name__ == "__main__":
    main()

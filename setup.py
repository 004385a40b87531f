"""ament_python set-up for clip_state_recognition."""

from __future__ import annotations

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "clip_state_recognition"
HERE = Path(__file__).resolve().parent


def tree_data_files(folder: str) -> list[tuple[str, list[str]]]:
    """Install every file under ``folder`` into ``share/<pkg>/<folder>``, keeping sub-folders."""
    entries: dict[str, list[str]] = {}
    for path in sorted((HERE / folder).rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts:
            relative = path.relative_to(HERE)
            target = str(Path("share") / PACKAGE / relative.parent)
            entries.setdefault(target, []).append(str(relative))
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    package_data={PACKAGE: ["py.typed", "models/*/*", "model_configs/*.json",
                           "labeler/static/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *tree_data_files("recognizers"),
        *tree_data_files("launch"),
        *tree_data_files("config"),
        *tree_data_files("data"),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="clip_state_recognition maintainers",
    maintainer_email="maintainers@clip-state-recognition.invalid",
    description="CLIP-based binary state recognition for robots, with optimised prompt weights.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            f"clip-state = {PACKAGE}.cli.main:main",
            f"state_recognizer = {PACKAGE}.ros.node_main:main",
        ],
    },
)

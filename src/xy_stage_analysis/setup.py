from glob import glob

from setuptools import find_packages, setup

package_name = "xy_stage_analysis"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/toolpaths", glob("config/toolpaths/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="xy-stage developers",
    maintainer_email="dev@xy-stage.invalid",
    description=(
        "Analysis without ROS: presets, batch engine, metrics, bags, runs, resim, reports, sweeps, Rerun."
    ),
    license="Apache-2.0",
    entry_points={"console_scripts": []},
)

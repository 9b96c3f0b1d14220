from setuptools import find_packages, setup

package_name = "xy_stage_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="xy-stage developers",
    maintainer_email="dev@xy-stage.invalid",
    description=(
        "Plant core of a two-axis PMSM-driven X-Y stage (Eq. 1-6, stick-slip friction) and the stage node."
    ),
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "stage_node = xy_stage_sim.stage_node:main",
    ]},
)

from setuptools import find_packages, setup

package_name = "xy_stage_drive"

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
        "Drives behind the stage contract: UDP protocol, emulator, bridge node, conformance, fault proxy."
    ),
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "bridge_node = xy_stage_drive.bridge_node:main",
    ]},
)

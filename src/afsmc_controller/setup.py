from setuptools import find_packages, setup

package_name = "afsmc_controller"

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
        "FSMC-sgn, FSMC-sat and AFSMC axis controllers: the control-law core and the per-axis "
        "controller node."
    ),
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "controller_node = afsmc_controller.controller_node:main",
    ]},
)

from glob import glob

from setuptools import find_packages, setup

package_name = "gn_model"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["fused_kernel.cpp"]},  # the fused GN kernel, compiled on first use
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="gn-adapt developers",
    maintainer_email="gn-adapt@example.com",
    description="Graph-network and MLP forward models of the robot, trained online from an aggregated buffer.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": ["model_node = gn_model.node:main"]},
)

"""ament_python bringup package: params file, launch file and `ros2 run` entry points.

The executables wrap the entry points of the escort-teams project (escort_sim.ros.sim_node,
escort_agent.ros.agent_node), so `ros2 run escort_bringup escort_sim` is `escort-sim`.
"""

from glob import glob

from setuptools import setup

package_name = "escort_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=[],
    py_modules=[],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="escort-teams",
    maintainer_email="escort-teams@example.com",
    description="Bringup for the distributed defensive-escort system (sim + escort nodes).",
    license="MIT",
    entry_points={
        "console_scripts": [
            "escort_sim = escort_sim.ros.sim_node:main",
            "escort_agent = escort_agent.ros.agent_node:main",
            "escort_launch = escort_agent.ros.launcher:main",
        ],
    },
)

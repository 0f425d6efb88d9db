from glob import glob

from setuptools import find_packages, setup

package_name = "agile_nav"

# Every executable `ros2 run agile_nav <name>` knows: name -> module:function.
EXECUTABLES = {
    "sim": "agile_nav.nodes.sim_node:main",
    "odometry": "agile_nav.nodes.odometry_node:main",
    "mapping": "agile_nav.nodes.mapping_node:main",
    "planner": "agile_nav.nodes.planner_node:main",
    "controller": "agile_nav.nodes.controller_node:main",
    "recorder": "agile_nav.nodes.recorder_node:main",
    "send_goal": "agile_nav.nodes.send_goal:main",
    "monitor": "agile_nav.nodes.monitor_node:main",
    "plan": "agile_nav.planning.cli:main",
    "report": "agile_nav.eval.report:main",
    "identify": "agile_nav.eval.identify:main",
    "reindex": "agile_nav.bag_reindex:main",
}

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={"agile_nav": ["robot/*.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/worlds", glob("config/worlds/*.yaml")),
        ("share/" + package_name + "/config", glob("config/*.rviz") + glob("config/*.json")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="agile_nav developers",
    maintainer_email="dev@agile-nav.invalid",
    description="Anisotropy-aware agile navigation for quadruped robots",
    license="BSD-3-Clause",
    tests_require=["pytest"],
    entry_points={"console_scripts": [f"{k} = {v}" for k, v in EXECUTABLES.items()]},
)

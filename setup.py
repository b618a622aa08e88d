from glob import glob

from setuptools import find_packages, setup

package_name = "reconfig_insmc"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/foxglove", glob("foxglove/*.json")),
    ],
    package_data={package_name: []},
    install_requires=["setuptools"],
    # studies on a dask.distributed cluster (reconfig-insmc ... --scheduler ADDRESS)
    extras_require={"distributed": ["distributed==2026.8.0", "dask==2026.8.0"]},
    zip_safe=True,
    maintainer="reconfig_insmc maintainers",
    maintainer_email="maintainers@reconfig-insmc.invalid",
    description=(
        "Decentralized INSMC for constrained reconfigurable manipulators with harmonic drives"
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "reconfig-insmc = reconfig_insmc.cli:main",
            "module_controller = reconfig_insmc.ros.module_controller:main",
            "plant_simulator = reconfig_insmc.ros.plant_simulator:main",
            "mcap_recorder = reconfig_insmc.ros.mcap_recorder:main",
            "mcap_player = reconfig_insmc.ros.mcap_player:main",
            "arm_host = reconfig_insmc.ros.arm_host:main",
        ],
        # the decentralized laws (docs/controllers.md): a user's package registers its own here
        "reconfig_insmc.controllers": [
            "insmc = reconfig_insmc.core.controllers:INSMCController",
            "smc = reconfig_insmc.core.controllers:SMCController",
            "pid = reconfig_insmc.core.baselines:PIDController",
            "adrc = reconfig_insmc.core.baselines:ADRCController",
        ],
    },
)

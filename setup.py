"""Build script of the ament_python package ``emps_control``."""

from glob import glob

from setuptools import setup

PACKAGE = "emps_control"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE, f"{PACKAGE}.nodes", "emps_plant_sim"],
    # The parameter schemas are package data: the modules that validate with them find them
    # next to themselves in a source tree, an editable install, a wheel or a colcon install.
    package_data={PACKAGE: ["schema/*.yaml"], "emps_plant_sim": ["schema/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml") + glob("config/*.xml"))),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
        (f"share/{PACKAGE}/data/emps_benchmark", sorted(glob("data/emps_benchmark/*"))),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="emps_control maintainers",
    maintainer_email="emps@example.com",
    description="EMPS plant simulator and observer-based controller with friction compensation.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "plant_sim = emps_control.nodes.plant_node:main",
            "emps_plant_report = emps_control.plant_report:main",
            "reference_generator = emps_control.nodes.reference_node:main",
            "controller = emps_control.nodes.controller_node:main",
            "recorder = emps_control.nodes.recorder_node:main",
            "emps_evaluate = emps_control.evaluate:main",
            "emps_design_report = emps_control.design_report:main",
            "emps_demo = emps_control.demo:main",
            "emps_identify = emps_control.identify:main",
            "emps_rig_replay = emps_control.rig:main",
            "emps_bag_reindex = emps_control.bag_reindex:main",
            "emps_parameter_doc = emps_control.parameter_doc:main",
        ],
    },
)

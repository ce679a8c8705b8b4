from glob import glob

from setuptools import find_packages, setup

package_name = "ego_global_optimizer"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["models/*.pt", "models/*.json", "models/ablation/*.pt", "models/ablation/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="egomocap maintainers",
    maintainer_email="maintainers@egomocap.invalid",
    description="Spatio-temporal optimisation of egocentric poses with learned motion priors and camera odometry, to world-frame skeletons",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": ["node = " + package_name + ".entry_point:main"]},
)

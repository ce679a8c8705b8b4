from setuptools import find_packages, setup

package_name = "ego_msgs_py"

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
    maintainer="egomocap maintainers",
    maintainer_email="maintainers@egomocap.invalid",
    description="Skeleton, fisheye camera model, message conversions, topics and QoS",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
)

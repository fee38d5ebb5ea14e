"""Install the xy_tune_common ament_python package."""
from setuptools import find_packages, setup

package_name = 'xy_tune_common'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='xy-servo-tune developers',
    maintainer_email='dev@xy-servo-tune.invalid',
    description='What every package of the graph shares: names, parameter specs, params files, '
                'gain bounds, QoS, the node runner, ROS parameter and diagnostics helpers.',
    license='Apache-2.0',
)

"""Install the servo_axis_sim ament_python package."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'servo_axis_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='xy-servo-tune developers',
    maintainer_email='dev@xy-servo-tune.invalid',
    description='Simulated X-Y feed axes and the circular-trajectory interpolator node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'axis_sim = servo_axis_sim.axis_sim_node:main',
            'trajectory = servo_axis_sim.trajectory_node:main',
        ],
    },
)

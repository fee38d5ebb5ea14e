"""Install the ipso_tuner ament_python package."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'ipso_tuner'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='xy-servo-tune developers',
    maintainer_email='dev@xy-servo-tune.invalid',
    description='IPSO and standard-PSO tuning of the X-Y servo gains, tuner node and xy_tune.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ipso_tuner = ipso_tuner.ipso_tuner_node:main',
            'xy_tune = ipso_tuner.xy_tune:main',
        ],
    },
)

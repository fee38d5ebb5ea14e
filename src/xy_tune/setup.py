"""Install the xy_tune ament_python package."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'xy_tune'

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
    description='The xy_tune command: tunings on the twin and through the graph, run '
                'directories, the process graph, bags, reports, apply and frf.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'xy_tune = xy_tune.cli:main',
        ],
    },
)

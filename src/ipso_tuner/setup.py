"""Install the ipso_tuner ament_python package."""
from setuptools import find_packages, setup

package_name = 'ipso_tuner'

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
    description='IPSO and standard PSO, the tuning driver and the tuner node of the X-Y servo '
                'gains.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ipso_tuner = ipso_tuner.ipso_tuner_node:main',
        ],
    },
)

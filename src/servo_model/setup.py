"""Install the servo_model ament_python package."""
from setuptools import find_packages, setup

package_name = 'servo_model'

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
    description='The drive cascade closed on a plant frequency response and its stability '
                'margins, and the frequency-response measurement protocol (no ROS, no '
                'simulator): shared by the axis nodes and the tuner.',
    license='Apache-2.0',
)

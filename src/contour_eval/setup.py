"""Install the contour_eval ament_python package."""
from setuptools import find_packages, setup

package_name = 'contour_eval'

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
    description="Tracking (the paper's fitness) and contour error for every circle period.",
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'contour_evaluator = contour_eval.contour_evaluator_node:main',
        ],
    },
)

"""flexbot_description: the robot's URDF and the NOMINAL model every node but the sim works from."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'flexbot_description'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/urdf', glob('urdf/*.urdf')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='FlexBot developers',
    maintainer_email='flexbot@example.com',
    description='URDF and nominal model (catalogue-like parameters, two-mass joints) of the '
                'FANUC M-16iB/20-like arm',
    license='Apache-2.0',
    tests_require=['pytest'],
)

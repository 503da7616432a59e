"""flexbot_sim: the simulated flexible-joint robot (see README.md, DESIGN.md section 1)."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'flexbot_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # node components by name (flexbot_runtime.components): how the stack loads SimNode
        ('share/ament_index/resource_index/flexbot_components',
         ['resource/components/' + package_name]),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='FlexBot developers',
    maintainer_email='flexbot@example.com',
    description='Simulated FANUC M-16iB/20-like robot with flexible joints',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'sim = flexbot_sim.sim_node:main',
        ],
    },
)

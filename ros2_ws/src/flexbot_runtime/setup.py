"""flexbot_runtime: the ROS plumbing the per-sample nodes share (codecs, stream QoS, spinning)."""
from setuptools import find_packages, setup

package_name = 'flexbot_runtime'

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
    maintainer='FlexBot developers',
    maintainer_email='flexbot@example.com',
    description='Shared ROS plumbing of the FlexBot per-sample nodes: wire codecs of the '
                'per-sample messages, the stream QoS of the topic contract, spin helpers',
    license='Apache-2.0',
    tests_require=['pytest'],
)

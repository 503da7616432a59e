"""flexbot_tuning: tuning, identification and shaping nodes (see README.md)."""
from setuptools import find_packages, setup

package_name = 'flexbot_tuning'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # node components by name (flexbot_runtime.components): `stack --with-tuning`
        ('share/ament_index/resource_index/flexbot_components',
         ['resource/components/' + package_name]),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='FlexBot developers',
    maintainer_email='flexbot@example.com',
    description='FlexBot extremum-seeking tuning, identification and input shaping nodes',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'tuner = flexbot_tuning.tuner_node:main',
            'tune = flexbot_tuning.tune_cli:main',
            'identifier = flexbot_tuning.identifier_node:main',
            'identify = flexbot_tuning.identify_cli:main',
            'shaper = flexbot_tuning.shaper_node:main',
            'shape = flexbot_tuning.shape_cli:main',
            'dob_range = flexbot_tuning.dob_range:main',
        ],
    },
)

from glob import glob

from setuptools import find_packages, setup

package_name = 'coto_planner'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['presets/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='coto developers',
    maintainer_email='coto@example.com',
    description='CasADi trajectory optimizer of CoTO-PPO, the TO-only controller, and the plan service node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'planner = coto_planner.planner_node:main',
        ],
    },
)

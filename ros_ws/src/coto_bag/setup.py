from glob import glob

from setuptools import find_packages, setup

package_name = 'coto_bag'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='coto developers',
    maintainer_email='coto@example.com',
    description='rosbag2-format MCAP recorder, replay and report for the coto graph.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = coto_bag.recorder_node:main',
            'replay = coto_bag.replay_node:main',
            'live_view = coto_bag.live_view_node:main',
        ],
    },
)

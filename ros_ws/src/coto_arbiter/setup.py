from glob import glob

from setuptools import find_packages, setup

package_name = 'coto_arbiter'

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
    description='CoTO-PPO arbitration (Algorithm 1), in-process trainer and the arbiter node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'arbiter = coto_arbiter.arbiter_node:main',
            'continuation = coto_arbiter.continuation_node:main',
        ],
    },
)

from setuptools import find_packages, setup

package_name = 'coto_cli'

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
    maintainer='coto developers',
    maintainer_email='coto@example.com',
    description='The coto command line: train, evaluate and report on CoTO-PPO.',
    license='Apache-2.0',
    # A command-line tool, not a node: it goes to bin/ (on PATH after sourcing), not lib/<package>/.
    entry_points={'console_scripts': ['coto = coto_cli.main:main']},
)

from setuptools import find_packages, setup

package_name = 'coto_config'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools', 'PyYAML'],
    zip_safe=True,
    maintainer='coto developers',
    maintainer_email='coto@example.com',
    description='The one configuration path of coto: typed dataclass options, YAML and key=value overrides, '
                'and the command-line flags derived from them (pure Python, no ROS).',
    license='Apache-2.0',
)

from setuptools import find_packages, setup

package_name = 'coto_ros'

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
    description="The ROS 2 plumbing every coto node shares: one main(), its parameters from one configuration "
                "mechanism, and the background node.",
    license='Apache-2.0',
)

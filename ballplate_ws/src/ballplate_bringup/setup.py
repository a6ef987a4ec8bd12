from setuptools import find_packages, setup

package_name = 'ballplate_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='ballplate developers',
    maintainer_email='dev@ballplate.invalid',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'experiment = ballplate_bringup.experiment:main',
            'emulated_plant = ballplate_bringup.emulated_plant:main',
            'sweep = ballplate_bringup.sweep:main',
            'viewer = ballplate_bringup.viewer_node:main',
            'observers = ballplate_bringup.observers:main',
        ],
    },
)

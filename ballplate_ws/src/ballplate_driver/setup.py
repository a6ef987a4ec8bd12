from glob import glob

from setuptools import find_packages, setup

package_name = 'ballplate_driver'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob(package_name + '/config/*.yaml')),
    ],
    install_requires=['setuptools'],
    package_data={package_name: ['config/*.yaml']},
    zip_safe=False,
    maintainer='ballplate developers',
    maintainer_email='dev@ballplate.invalid',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'driver = ballplate_driver.driver_node:main',
            'xm430_emulator = ballplate_driver.emulator:main',
            'torque_off = ballplate_driver.torque_off:main',
        ],
    },
)

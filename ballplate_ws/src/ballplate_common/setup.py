from glob import glob

from setuptools import find_packages, setup

package_name = 'ballplate_common'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (
            'share/' + package_name + '/config',
            glob(package_name + '/config/*.yaml')
            + glob(package_name + '/config/*.json')
            + glob(package_name + '/config/*.xml'),
        ),
    ],
    install_requires=['setuptools'],
    package_data={package_name: ['config/*.yaml', 'config/*.json', 'config/*.xml']},
    zip_safe=False,
    maintainer='ballplate developers',
    maintainer_email='dev@ballplate.invalid',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={
        'console_scripts': [],
    },
)

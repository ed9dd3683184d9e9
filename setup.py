from catkin_pkg.python_setup import generate_distutils_setup
from setuptools import setup

PACKAGES = ['yolo_store'] + ['yolo_store.' + p for p in ('cli', 'conversions', 'detection', 'evaluation', 'mapping',
                                             'nodes', 'storage')]
setup(**generate_distutils_setup(packages=PACKAGES, package_dir={'': 'src'}))

"""ament_python package ankle_estimator: estimators (ankle_estimator) and gait simulator (ankle_sim)."""
from glob import glob

from setuptools import Extension, find_packages, setup

PACKAGE = 'ankle_estimator'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=['ankle_estimator', 'ankle_estimator.*', 'ankle_sim', 'ankle_sim.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
        ('share/' + PACKAGE + '/viz', glob('viz/*.rviz') + glob('viz/*.json')),
    ],
    package_data={'ankle_estimator': ['models/*.safetensors', 'models/*.json']},
    include_package_data=True,
    install_requires=['setuptools'],
    # the C backend of the 'ukf' and 'hybrid' estimators (ankle_estimator/core/native.py)
    ext_modules=[Extension('ankle_estimator.core._native', sources=sorted(glob('native/*.c')),
                           depends=glob('native/*.h'), extra_compile_args=['-O2'])],
    zip_safe=False,
    maintainer='ankle_estimator maintainers',
    maintainer_email='maintainers@ankle-estimator.org',
    description='Ankle angle and GRF estimation for powered ankle-foot prostheses (hybrid LSTM-UKF).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim_node = ankle_estimator.entry:sim_node',
            'ankle_sim_bag = ankle_sim.sim_bag:main',
            'ankle_record = ankle_estimator.entry:ankle_record',
            'hybrid_node = ankle_estimator.entry:hybrid_node',
            'imu_adapter_node = ankle_estimator.entry:imu_adapter_node',
            'ankle_train = ankle_estimator.training.train:main',
            'ankle_replay = ankle_estimator.entry:ankle_replay',
            'ankle_eval = ankle_estimator.entry:ankle_eval',
            'ankle_calibrate = ankle_estimator.entry:ankle_calibrate',
            'ankle_imu_adapt = ankle_estimator.entry:ankle_imu_adapt',
            'ankle_demo = ankle_estimator.evaluation.demo:main',
            'ankle_import = ankle_estimator.labdata.cli:main',
        ],
    },
)

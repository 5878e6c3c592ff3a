"""What the LSTM predicts, without torch: output names, units and the log-variance range
(shared by the torch model, the model files and the numpy inference)."""

#: Estimated outputs, their physical units before normalization.
OUTPUTS = ('theta', 'theta_dot', 'grf_z_bw', 'torque_bw')
OUTPUT_UNITS = {'theta': 'rad', 'theta_dot': 'rad/s', 'grf_z_bw': 'BW (F_z / (m g))',
                'torque_bw': 'BW m (GRF moment about the ankle / (m g))'}

#: Log-variance range [normalized units^2]: keeps exp() finite and the NLL bounded.
LOGVAR_MIN, LOGVAR_MAX = -14.0, 4.0

"""The fuzzy-gain trajectory tracker of Resende et al. and its tanh baseline.

Pure functions and numpy; imports nothing from ``p3dx``. The control loop talks to a
robot only through the ``RobotPort`` protocol in ``controller.loop``.
"""

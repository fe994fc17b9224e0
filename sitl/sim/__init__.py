"""The simulated world: the chapter-6 experiments (``scenarios``), the IMU that senses them (``imu_model``),
and the world the closed loop flies in: the vehicle (rigid body, gusts, shoves) and its attitude controller.
Plain physics and control: ``sim`` never imports the harness (``sitl.harness``), which drives it.
"""

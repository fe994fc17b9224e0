"""The simulated world the closed loop flies in: the vehicle (rigid body, gusts, shoves) and its attitude
controller. Plain physics and control: ``sim`` never imports the harness (``sitl.harness``), which drives it.

``sitl.scenarios`` and ``sitl.imu_model`` belong here too and move in once the branch editing them has landed.
"""

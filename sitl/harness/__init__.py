"""The SITL harness: the emulated MTi, the real daemon and a MAVLink receiver, and the verdict on what arrived.

``acf-bridge sitl`` (``cli``) runs it; ``runner`` starts and stops the three parts, ``receiver`` stands for the
autopilot, ``compare`` turns what arrived into the table's figures, ``report`` prints and plots them.
"""

"""ehb_hil: a ROS 2 Jazzy rig emulator for the HIL test of an EHB gear-drive servo."""

__version__ = "0.1.0"

"""Example controller for the ehb_hil rig (see state_feedback.py); written against the topic contract only."""

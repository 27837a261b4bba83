"""PX4-style flight controller: estimators, observer, NDI position control, attitude loop."""

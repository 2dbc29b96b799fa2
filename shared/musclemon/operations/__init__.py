"""Commands for the people who run a ward: the demo, the router, the ward's certificates and zenoh
configurations, a bed's setup and calibration.
"""

"""Commands for the physiotherapist: the session report and the progress across sessions, with what
they need to read recordings.
"""

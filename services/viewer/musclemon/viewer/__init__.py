"""The nurse-station viewer: a live Rerun dashboard with alarms for many beds (services/viewer/README.md)."""

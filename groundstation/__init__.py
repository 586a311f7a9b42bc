"""Ground-station library and the `taipan-gcs` command."""

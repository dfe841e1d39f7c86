"""MLflow: the one client of the tracking server and registry (`runs`), and the figures logged to it (`plots`)."""

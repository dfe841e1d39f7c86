"""The command line: the verb table (`main`), its argument parsing, one-line input errors, signals, and the main
job (`talon demo`)."""

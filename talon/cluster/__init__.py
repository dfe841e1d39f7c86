"""Ray: the address checks made before anything starts (`network`), the local head and job submission (`head`),
and the connection a process makes (`session`)."""

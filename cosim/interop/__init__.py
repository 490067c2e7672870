"""Other tools: the FMU/SSP export, running an SSP in our master, the libcosim plant."""

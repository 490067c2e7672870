"""The co-simulation: one run (``cosim.run``), many (``cosim.batch``), other tools
(``cosim.interop``), files and figures (``cosim.files``), the offline vision check
(``cosim.vision``) and the command line (``cosim.cli``)."""

"""The offline vision check: rendering the co-simulated plant and checking the image pipeline
against ground truth."""

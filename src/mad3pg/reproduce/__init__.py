"""Reproducing the paper: the grid (``grid``), running it (``runner``), and the report and
figures drawn from run folders alone (``aggregate``, ``figures``, ``report``). Only ``runner``
imports the training code."""

"""Demonstrations: the privileged expert that drives them, the HDF5 dataset file (record, read,
check, recode) and its export to Minari. Imports the tasks and the layers below them."""

"""The scripts that rerun the paper's experiments and draw its figures (run them as ``python -m zoo_scripts.<name>``)."""

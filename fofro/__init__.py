"""The ``fofro`` application: the command line and the orchestration of the other packages
(SITL stacks, benchmarks, the paper reproduction)."""

"""``fofro campaign``: many flights of a scenario with varied airframes and disturbances.

:mod:`~fofro.campaign.engine` flies a batch of vehicles at once (numpy over the vehicles),
:mod:`~fofro.campaign.spec` says what varies and samples it, :mod:`~fofro.campaign.runner`
shards and judges, :mod:`~fofro.campaign.distributed` runs shards on Dask,
:mod:`~fofro.campaign.sitl` flies members as SITL stacks and :mod:`~fofro.campaign.report`
writes the outputs.
"""

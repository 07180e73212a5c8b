"""Monte-Carlo campaigns: many randomised closed-loop flights, run on Dask, stored in SQLite.

:mod:`lbmpc.campaign.executor` runs batches of tasks on a Dask cluster (or in this
process) and hands their results back as they finish; :mod:`lbmpc.campaign.store`
keeps a campaign's draws and results in one crash-safe SQLite file.
"""

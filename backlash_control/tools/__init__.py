"""The tools around the nodes: the launcher (process set, bag tap, retune schedule, run protocol),
the recorder and bag reader, replay, the parameter client, recorded runs read back, plots, and the
workflows the commands run (design report, experiments, reproduce, sensitivity).
"""

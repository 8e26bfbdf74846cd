"""The applications that run many trainings and read their run folders: the comparison matrix and its report
(:mod:`.compare`, :mod:`.report`, :mod:`.matrix`), the results table (:mod:`.results`), the reward tuner
(:mod:`.tune_rewards`), the training subprocesses (:mod:`.processes`) and the task-validity table
(:mod:`.task_validity`).

They build on the library (``sb3_quadq.quadq``, ``sb3_quadq.envs``, the checkpoint evaluation, the RL Zoo entry
point, the figures of one run and the run-folder reader :mod:`sb3_quadq.run_folder`), which imports none of them.
"""

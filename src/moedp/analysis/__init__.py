"""Skill-decomposition analysis of MoE-DP runs (`moedp analyze`; paper Sec. III-C, IV-E).

metrics.py  utilisation, router entropy, expert x subtask co-occurrence, purity, NMI (numpy only)
demos.py    the trained encoder + router over every demonstration step, offline
skills.py   builds the run's SkillMap from its demos (the map: moedp.run_folder.skill_map)
plots.py    activation timelines, co-occurrence matrix, utilisation bars (PNG)
overlay.py  rollout videos with the dominant expert and the subtask drawn on every frame
analyze.py  the whole analysis of a run, as `moedp analyze` runs it
"""

"""Skills: which experts carry which subtask of a task (paper Fig. 4), what control forces.

skill_map.py  the SkillMap type and RUN/skill_map.json (written by `moedp analyze`)
build.py      building a run's SkillMap from its demos (the encoder and router run offline)
demo_space.py where an observation lies among the demos (nearest demo steps per subtask), for diagnosis
"""

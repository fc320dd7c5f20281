"""analysis stage: what the results say.

results (read an eval directory), importance (random-forest Gini importance of the features per
metric), plots (matplotlib figures), render / grasp_renders (MuJoCo offscreen stress renders and
the GIF of one grasp), pipeline (``mjdefgrasp analyze``), report (``mjdefgrasp report``, one HTML
file), synthetic (a fixture results directory in the eval layout), directions (the 16 directions).
Modules that render import mujoco's GL backends; import them only when rendering.
"""

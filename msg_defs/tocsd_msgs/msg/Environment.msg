# Named preset ("handrails", "chimney", "flat"), or "" for a custom environment given entirely by
# `surfaces`. With a preset, `surfaces` are added to the preset's surfaces (names must be unique).
string preset
Surface[] surfaces

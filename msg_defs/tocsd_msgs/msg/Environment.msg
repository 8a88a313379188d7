# Named preset ("handrails", "chimney", "flat"), or "" for a custom environment
# given entirely by `surfaces`. With a preset, `surfaces` must be empty.
string preset
Surface[] surfaces

# The rest pose: every joint unrotated, mean shape, no translation.
# Works with any model. An empty file means the same.
pose: {}

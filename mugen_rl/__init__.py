"""MuGen trainer: world model, VQ teacher/student, runners."""

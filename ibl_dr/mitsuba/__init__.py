"""Mitsuba 3 / Dr.Jit: scene dicts from scene specs, emitters from arrays, ray casts and renders."""

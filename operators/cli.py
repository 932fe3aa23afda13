"""Placeholder replaced below."""
def register(): pass
def unregister(): pass

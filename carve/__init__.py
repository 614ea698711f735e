"""carve"""

"""The delivery environment's rooms: request board, cargo rules, rewards, spaces, physics bridge, rendering.

The public entry point is :mod:`swarm.delivery_v0`.
"""

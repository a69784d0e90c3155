"""Chunk policies behind the ChunkPolicy protocol (see ``psmc.protocols``).

Submodules are imported explicitly (``from policies.tabular import TabularPolicy``) so that
importing this package never pulls in torch.
"""

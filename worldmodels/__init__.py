"""World models behind the WorldModel protocol (see ``psmc.protocols``).

Submodules are imported explicitly (``from worldmodels.discrete import TabularWorld``) so that
importing this package never pulls in heavy optional dependencies such as ManiSkill or torch.
"""

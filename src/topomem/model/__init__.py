"""The model of SPEC.md: the I-RKM core, its two layers (EPMN places, SMN regions), labels, the frame record, input checks, and a read-only map view.

May import topomem.engine, topomem.params and topomem.slam.geometry; never io, eval, nav, sim or the memory facade.
"""

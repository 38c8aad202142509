"""Sources of demonstrations: LIBERO's HDF5 format (:mod:`.libero_hdf5`), the scripted expert
(:mod:`.expert`) and the
demo generator that drives it (:mod:`.demos`, :mod:`.scripted`)."""

"""Part level: a part's profiles -> its 3D model, deviation map, defects,
holes, form and verdict (inspect is the whole part's route)."""

"""What the road asks of a driver: routes over the town (the paper's short and long routes,
seeded random ones), infractions and their penalties, and the scores of an episode (route
completion, driving score, the paper's score); `batched`: progress and infractions over many worlds
at once. Imports mjdrive.sim and mjdrive.utils."""

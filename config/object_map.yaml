# object_map: fuses the stored boxes into one object per real object, publishes RViz markers.
# mongodb_uri and map_frame are set by the launch file.
database: message_store            # database of the message history (mongodb_store default)
collection: message_store          # collection of the stored pom_Arrays
objects_collection: objects        # fused objects + map state (same server); deleted ones go to objects_trash
persist: true                      # keep the fused map in objects_collection (restart without re-reading the history)
poll_rate: 2.0                     # Hz; the map also wakes on every /yolo_store/pom_array
publish_rate: 1.0                  # Hz; the latched MarkerArray is re-published at this rate
max_arrays_per_update: 2000        # arrays fused before the map is saved and published (a rebuild goes on at once)
db_retry_s: 2.0                    # s between tries while the database is away
# Fusion (thesis Section 5.3)
confidence_threshold: 0.35         # boxes below this detector confidence are ignored
excluded_classes: [person]         # classes that never enter the map (people move)
sphere_classes: [apple, orange, sports ball]
cylinder_classes: [cup, bottle, vase]   # every other class is a cube
shape_scale: {cube: 1.0, sphere: 0.9, cylinder: 0.9}   # marker extent = fused size * factor
weight_increment: 1.0              # weight of one detection
match_radius_factor: 0.5           # a box replaces objects closer than this times its largest extent
merge_across_classes: false        # true: a box merges into objects of any class
confusable_classes:                # classes a box may merge across (the thesis's orange seen as apple)
  - [apple, orange]
# Markers
marker_alpha: 0.8
text_height: 0.06                  # m, height of the label text

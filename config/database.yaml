# Parameters of the database node (node name "database"); see doc/database.md.
# mongodb_uri and environment come from launch/database.launch.
database: message_store       # mongodb_store's default database
collection: message_store     # mongodb_store's default collection
name: ""                      # _meta.name of stored arrays (left out when empty)
spool_path: ""                # "" = $ROS_HOME/yolo_store/<environment>/spool/<node>/<database>.<collection>.spool
                              # (one per node, locked: two nodes never share one)
server_timeout_s: 1.5         # how long any one server operation may wait (a store is then spooled)
retry_initial_s: 0.2          # first retry delay while the server is unreachable
retry_max_s: 5.0              # longest retry delay (the delay doubles up to this)

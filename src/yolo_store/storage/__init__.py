"""The database: the pom_Array history, the fused objects, the spool, the local server process, URIs."""

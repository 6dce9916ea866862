# Remote commands (issue 8): upload, jobs, job, cancel, stats, keygen; RemoteMapService
# (remote_service.cpp, OpenRemoteMapService of client/map_service.h) makes the store verbs
# (maps, versions, show, history, diff, export, rollback, tag) work with --server.
list(APPEND MAPKEEP_CLIENT_SOURCES cmd_remote_upload.cpp cmd_remote_jobs.cpp cmd_remote_keygen.cpp
     remote_service.cpp)
list(APPEND MAPKEEP_CLIENT_DEPS mapkeep_proto)

mapkeep_add_test(proto_test
  SOURCES wire_test.cpp
  DEPS mapkeep_proto)

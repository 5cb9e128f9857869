// expect: line 2: does not exist
load_volume("no_such_cloud.vol");

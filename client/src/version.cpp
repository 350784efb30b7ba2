// scenekb::client sources live here.

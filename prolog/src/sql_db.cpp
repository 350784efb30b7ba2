#include "sql_db.h"

#include <charconv>
#include <system_error>

namespace scenekb::prolog::sql {

bool Db::QueryInt(std::string_view portable, int64_t* out) {
  auto s = Prepare(portable);
  if (!s) return false;
  bool row = s->Next();
  *out = row && !s->IsNull(0) ? s->Int(0) : -1;
  return !s->failed();
}

bool IsPostgresLocation(const std::string& location) {
  return location.rfind("postgresql:", 0) == 0 || location.rfind("postgres:", 0) == 0 ||
         location.find('=') != std::string::npos;
}

Result<std::unique_ptr<Db>> OpenReader(const std::string& location, const std::string& robot,
                                       bool postgres) {
  if (postgres) return OpenPostgresReader(location, robot);
  return OpenSqliteReader(location);
}

std::string DoubleText(double v) {
  char buf[64];
  auto [end, ec] = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, ec == std::errc() ? end : buf);
}

#ifndef SCENEKB_HAVE_POSTGRES
namespace {
Status NoPostgres(const std::string& location) {
  return Status::InvalidArgument("history " + location +
                                 ": this scenekbd was built without PostgreSQL "
                                 "(cmake -DSCENEKB_POSTGRES=ON, libpq-dev)");
}
}  // namespace

Result<std::unique_ptr<Db>> OpenPostgresHistory(const std::string& location,
                                                const std::string&) {
  return NoPostgres(location);
}
Result<std::unique_ptr<Db>> OpenPostgresReader(const std::string& location, const std::string&) {
  return NoPostgres(location);
}
#endif

}  // namespace scenekb::prolog::sql

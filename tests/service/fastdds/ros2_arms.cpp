// A ROS 2-like node on eProsima Fast DDS, without ROS: it puts itself on the wire the way
// rmw_fastrtps does (one participant named "/" with user data "enclave=/;", DDS topics
// "rt/<ros topic>", type names "<pkg>::msg::dds_::<Type>_", keyless, CDR XCDR1 little
// endian), publishes sensor_msgs/JointState for two arms at a chosen rate and QoS and
// optionally reads the dualarm bridge's status and ros_discovery_info.
//
// Discovery setups (what rmw_fastrtps configures):
//   default            Fast DDS defaults: UDPv4 on every interface + shared memory, SPDP
//                      over multicast 239.255.0.1
//   --localhost humble ROS_LOCALHOST_ONLY=1 on Humble: builtin transports off, UDPv4 with
//                      interfaceWhiteList 127.0.0.1 + shared memory, multicast discovery on
//                      127.0.0.1, no initial peer
//   --localhost jazzy  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST on Jazzy: no multicast
//                      listening locator, initial peer 127.0.0.1 (participant ids
//                      0..--peers-range-1, Fast DDS's default 4)
//   --peer ADDR        an initial peer (ROS_STATIC_PEERS), repeatable
//
// Publishing: --rate HZ per arm (default 100, as joint_state_broadcaster), names
// <prefix>_A1..A7 (lbr_fri_ros2_stack), each arm on its own thread and timer, the right
// one half a period later; --seconds S of publishing (--left-seconds: the left arm stops
// earlier, to time the detection of a silent arm); --qos system (SystemDefaultsQoS on
// rmw_fastrtps: reliable, transient local, keep last 1), sensor (SensorDataQoS: best
// effort, volatile, keep last 5) or default (rclcpp::QoS(10): reliable, volatile, keep
// last 10); --wait-match waits until both writers matched a reader. --listen NS reads
// NS/status (diagnostic_msgs/DiagnosticArray) and counts states and faults; --info reads
// ros_discovery_info (rmw_dds_common/ParticipantEntitiesInfo, --gid-size 24 for Humble,
// 16 from Iron) and prints every sample.
//
// Output: one JSON object per line on stdout (events, then a summary); times are seconds
// on the steady clock since start ("t") and CLOCK_REALTIME ns where a stamp is compared.
//
//   g++ -std=c++17 -O2 ros2_arms.cpp -o ros2_arms -lfastrtps -lfastcdr -lpthread

#include <fastcdr/Cdr.h>
#include <fastcdr/FastBuffer.h>
#include <fastdds/dds/domain/DomainParticipant.hpp>
#include <fastdds/dds/domain/DomainParticipantFactory.hpp>
#include <fastdds/dds/publisher/DataWriter.hpp>
#include <fastdds/dds/publisher/DataWriterListener.hpp>
#include <fastdds/dds/publisher/Publisher.hpp>
#include <fastdds/dds/subscriber/DataReader.hpp>
#include <fastdds/dds/subscriber/DataReaderListener.hpp>
#include <fastdds/dds/subscriber/SampleInfo.hpp>
#include <fastdds/dds/subscriber/Subscriber.hpp>
#include <fastdds/dds/topic/TopicDataType.hpp>
#include <fastdds/dds/topic/TypeSupport.hpp>
#include <fastdds/rtps/transport/UDPv4TransportDescriptor.h>
#include <fastdds/rtps/transport/shared_mem/SharedMemTransportDescriptor.h>
#include <fastrtps/utils/IPLocator.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <map>
#include <mutex>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

using namespace eprosima::fastdds::dds;
using eprosima::fastrtps::rtps::SerializedPayload_t;
using eprosima::fastrtps::rtps::InstanceHandle_t;
namespace rtps = eprosima::fastrtps::rtps;

static std::mutex out_mx;
static const auto T0 = std::chrono::steady_clock::now();
static std::atomic<bool> stop_flag{false};

static double now_s() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - T0).count();
}
static long long wall_ns() {
  timespec ts;
  clock_gettime(CLOCK_REALTIME, &ts);
  return ts.tv_sec * 1000000000LL + ts.tv_nsec;
}
static void emit(const std::string& json) {
  std::lock_guard<std::mutex> g(out_mx);
  std::fputs(json.c_str(), stdout);
  std::fputc('\n', stdout);
  std::fflush(stdout);
}
static std::string hex(const unsigned char* p, size_t n) {
  static const char* d = "0123456789abcdef";
  std::string s;
  for (size_t i = 0; i < n; ++i) {
    s += d[p[i] >> 4];
    s += d[p[i] & 15];
  }
  return s;
}
static std::string guid_hex(const rtps::GUID_t& g) {
  unsigned char b[16];
  std::memcpy(b, g.guidPrefix.value, 12);
  std::memcpy(b + 12, g.entityId.value, 4);
  return hex(b, 16);
}
static std::string jstr(const std::string& s) {
  std::string o = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') o += '\\';
    if (static_cast<unsigned char>(c) < 0x20) continue;
    o += c;
  }
  return o + "\"";
}

// ----------------------------------------------------------------------------- types
struct JointState {
  int32_t sec = 0;
  uint32_t nanosec = 0;
  std::string frame_id;
  std::vector<std::string> name;
  std::vector<double> position, velocity, effort;
};

struct Status {  // the first DiagnosticStatus of a DiagnosticArray
  long long stamp = 0;
  uint8_t level = 0;
  std::string message;
  std::map<std::string, std::string> values;
};

struct NodeInfo {
  std::string ns, name;
  std::vector<std::string> readers, writers;
};
struct ParticipantInfo {
  std::string gid;
  std::vector<NodeInfo> nodes;
};

// A TopicDataType for a keyless ROS 2 message, encoded by hand with Fast CDR.
template <class T>
class RosType : public TopicDataType {
 public:
  using Ser = void (*)(eprosima::fastcdr::Cdr&, const T&);
  using Des = void (*)(eprosima::fastcdr::Cdr&, T&);
  RosType(const char* name, Ser s, Des d) : ser_(s), des_(d) {
    setName(name);
    m_typeSize = 8192;
    m_isGetKeyDefined = false;
    auto_fill_type_object(false);
    auto_fill_type_information(false);
  }
  bool serialize(void* data, SerializedPayload_t* payload) override {
    eprosima::fastcdr::FastBuffer fb(reinterpret_cast<char*>(payload->data), payload->max_size);
    eprosima::fastcdr::Cdr cdr(fb, eprosima::fastcdr::Cdr::DEFAULT_ENDIAN,
                               eprosima::fastcdr::Cdr::DDS_CDR);
    payload->encapsulation =
        cdr.endianness() == eprosima::fastcdr::Cdr::BIG_ENDIANNESS ? CDR_BE : CDR_LE;
    try {
      cdr.serialize_encapsulation();
      if (ser_ == nullptr) return false;
      ser_(cdr, *static_cast<T*>(data));
    } catch (...) {
      return false;
    }
    payload->length = static_cast<uint32_t>(cdr.getSerializedDataLength());
    return true;
  }
  bool deserialize(SerializedPayload_t* payload, void* data) override {
    eprosima::fastcdr::FastBuffer fb(reinterpret_cast<char*>(payload->data), payload->length);
    eprosima::fastcdr::Cdr cdr(fb, eprosima::fastcdr::Cdr::DEFAULT_ENDIAN,
                               eprosima::fastcdr::Cdr::DDS_CDR);
    try {
      cdr.read_encapsulation();
      if (des_ == nullptr) return false;
      des_(cdr, *static_cast<T*>(data));
    } catch (...) {
      return false;
    }
    return true;
  }
  std::function<uint32_t()> getSerializedSizeProvider(void* data) override {
    (void)data;  // an upper bound is enough (the payloads are a few hundred bytes)
    return [this]() -> uint32_t { return m_typeSize; };
  }
  void* createData() override { return new T(); }
  void deleteData(void* data) override { delete static_cast<T*>(data); }
  bool getKey(void*, InstanceHandle_t*, bool) override { return false; }

 private:
  Ser ser_;
  Des des_;
};

static void ser_js(eprosima::fastcdr::Cdr& c, const JointState& m) {
  c << m.sec << m.nanosec << m.frame_id << m.name << m.position << m.velocity << m.effort;
}
static void des_js(eprosima::fastcdr::Cdr& c, JointState& m) {
  c >> m.sec >> m.nanosec >> m.frame_id >> m.name >> m.position >> m.velocity >> m.effort;
}
static void des_status(eprosima::fastcdr::Cdr& c, Status& m) {
  int32_t sec;
  uint32_t nsec, n;
  std::string frame;
  c >> sec >> nsec >> frame >> n;
  m.stamp = sec * 1000000000LL + nsec;
  for (uint32_t i = 0; i < n; ++i) {
    uint8_t level;
    std::string name, message, hw;
    uint32_t nv;
    c >> level >> name >> message >> hw >> nv;
    for (uint32_t k = 0; k < nv; ++k) {
      std::string key, value;
      c >> key >> value;
      if (i == 0) m.values[key] = value;
    }
    if (i == 0) {
      m.level = level;
      m.message = message;
    }
  }
}
static size_t gid_size = 24;  // rmw_dds_common/Gid: 24 octets up to Humble, 16 from Iron
static std::string des_gid(eprosima::fastcdr::Cdr& c) {
  unsigned char b[24];
  for (size_t i = 0; i < gid_size; ++i) c >> b[i];
  return hex(b, gid_size);
}
static void des_pei(eprosima::fastcdr::Cdr& c, ParticipantInfo& m) {
  m.gid = des_gid(c);
  uint32_t n;
  c >> n;
  for (uint32_t i = 0; i < n; ++i) {
    NodeInfo ni;
    c >> ni.ns >> ni.name;
    uint32_t k;
    c >> k;  // reader_gid_seq
    for (uint32_t j = 0; j < k; ++j) ni.readers.push_back(des_gid(c));
    c >> k;  // writer_gid_seq
    for (uint32_t j = 0; j < k; ++j) ni.writers.push_back(des_gid(c));
    m.nodes.push_back(ni);
  }
}

// ----------------------------------------------------------------------------- listeners
class WriterListener : public DataWriterListener {
 public:
  explicit WriterListener(std::string topic) : topic_(std::move(topic)) {}
  void on_publication_matched(DataWriter*, const PublicationMatchedStatus& s) override {
    rtps::GUID_t g = rtps::iHandle2GUID(s.last_subscription_handle);
    matched = s.current_count;
    emit("{\"event\":\"matched\",\"kind\":\"writer\",\"topic\":" + jstr(topic_) +
         ",\"count\":" + std::to_string(s.current_count) + ",\"remote\":\"" + guid_hex(g) +
         "\",\"t\":" + std::to_string(now_s()) + "}");
  }
  std::atomic<int> matched{0};

 private:
  std::string topic_;
};

struct Counts {
  std::mutex mx;
  long long n = 0, level_ok = 0;
  std::map<std::string, long long> states, faults;
  long long min_stamp_left = -1, min_stamp_right = -1, first_judged_left = -1;
  double first_t = -1;
};

class StatusListener : public DataReaderListener {
 public:
  explicit StatusListener(std::string topic) : topic_(std::move(topic)) {}
  void on_subscription_matched(DataReader*, const SubscriptionMatchedStatus& s) override {
    rtps::GUID_t g = rtps::iHandle2GUID(s.last_publication_handle);
    emit("{\"event\":\"matched\",\"kind\":\"reader\",\"topic\":" + jstr(topic_) +
         ",\"count\":" + std::to_string(s.current_count) + ",\"remote\":\"" + guid_hex(g) +
         "\",\"t\":" + std::to_string(now_s()) + "}");
  }
  void on_data_available(DataReader* r) override {
    Status st;
    SampleInfo info;
    while (r->take_next_sample(&st, &info) == ReturnCode_t::RETCODE_OK) {
      if (!info.valid_data) continue;
      std::lock_guard<std::mutex> g(c.mx);
      c.n++;
      if (c.first_t < 0) c.first_t = now_s();
      c.states[st.values["state"]]++;
      if (!st.values["fault"].empty()) c.faults[st.values["fault"]]++;
      auto stamp = [](const std::string& s) { return s.empty() ? -1LL : std::stoll(s); };
      long long sl = stamp(st.values["stamp_left"]), sr = stamp(st.values["stamp_right"]);
      if (sl >= 0 && (c.min_stamp_left < 0 || sl < c.min_stamp_left)) c.min_stamp_left = sl;
      if (sr >= 0 && (c.min_stamp_right < 0 || sr < c.min_stamp_right)) c.min_stamp_right = sr;
      st = Status();
    }
  }
  Counts c;

 private:
  std::string topic_;
};

class InfoListener : public DataReaderListener {
 public:
  void on_subscription_matched(DataReader*, const SubscriptionMatchedStatus& s) override {
    rtps::GUID_t g = rtps::iHandle2GUID(s.last_publication_handle);
    emit("{\"event\":\"matched\",\"kind\":\"reader\",\"topic\":\"ros_discovery_info\","
         "\"count\":" + std::to_string(s.current_count) + ",\"remote\":\"" + guid_hex(g) +
         "\",\"t\":" + std::to_string(now_s()) + "}");
  }
  void on_data_available(DataReader* r) override {
    ParticipantInfo m;
    SampleInfo info;
    while (r->take_next_sample(&m, &info) == ReturnCode_t::RETCODE_OK) {
      if (!info.valid_data) continue;
      rtps::GUID_t w = info.sample_identity.writer_guid();
      std::ostringstream o;
      o << "{\"event\":\"discovery_info\",\"writer\":\"" << guid_hex(w) << "\",\"gid\":\""
        << m.gid << "\",\"nodes\":[";
      for (size_t i = 0; i < m.nodes.size(); ++i) {
        const NodeInfo& n = m.nodes[i];
        o << (i ? "," : "") << "{\"namespace\":" << jstr(n.ns) << ",\"name\":" << jstr(n.name)
          << ",\"readers\":[";
        for (size_t k = 0; k < n.readers.size(); ++k) o << (k ? "," : "") << '"' << n.readers[k] << '"';
        o << "],\"writers\":[";
        for (size_t k = 0; k < n.writers.size(); ++k) o << (k ? "," : "") << '"' << n.writers[k] << '"';
        o << "]}";
      }
      o << "],\"t\":" << now_s() << "}";
      emit(o.str());
      m = ParticipantInfo();
    }
  }
};

// ----------------------------------------------------------------------------- main
static void usage() {
  std::fputs(
      "ros2_arms [--domain N] [--rate HZ] [--seconds S] [--left-seconds S]\n"
      "          [--qos system|sensor|default]\n"
      "          [--localhost humble|jazzy] [--peer ADDR]... [--peers-range N]\n"
      "          [--left-topic T] [--right-topic T] [--left-prefix P] [--right-prefix P]\n"
      "          [--wait-match] [--listen NS] [--info] [--gid-size 24|16] [--linger S]\n",
      stderr);
}

int main(int argc, char** argv) {
  int domain = 0;
  double rate = 100.0, seconds = 10.0, linger = 1.0, left_seconds = -1.0;
  std::string qos = "system", localhost, listen_ns, left_topic = "/left/joint_states",
              right_topic = "/right/joint_states", left_prefix = "left", right_prefix = "right";
  std::vector<std::string> peers;
  int peers_range = 4;
  bool wait_match = false, info = false;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        usage();
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--domain") domain = std::stoi(next());
    else if (a == "--rate") rate = std::stod(next());
    else if (a == "--seconds") seconds = std::stod(next());
    else if (a == "--left-seconds") left_seconds = std::stod(next());
    else if (a == "--linger") linger = std::stod(next());
    else if (a == "--qos") qos = next();
    else if (a == "--localhost") localhost = next();
    else if (a == "--peer") peers.push_back(next());
    else if (a == "--peers-range") peers_range = std::stoi(next());
    else if (a == "--left-topic") left_topic = next();
    else if (a == "--right-topic") right_topic = next();
    else if (a == "--left-prefix") left_prefix = next();
    else if (a == "--right-prefix") right_prefix = next();
    else if (a == "--wait-match") wait_match = true;
    else if (a == "--listen") listen_ns = next();
    else if (a == "--info") info = true;
    else if (a == "--gid-size") gid_size = std::stoul(next());
    else {
      usage();
      return 2;
    }
  }
  if ((qos != "system" && qos != "sensor" && qos != "default") ||
      (!localhost.empty() && localhost != "humble" && localhost != "jazzy") ||
      (gid_size != 24 && gid_size != 16) || rate <= 0) {
    usage();
    return 2;
  }
  std::signal(SIGTERM, [](int) { stop_flag = true; });
  std::signal(SIGINT, [](int) { stop_flag = true; });

  DomainParticipantQos pq = DomainParticipantFactory::get_instance()->get_default_participant_qos();
  pq.name("/");
  std::string ud = "enclave=/;";
  pq.user_data().resize(ud.size() + 1);
  std::memcpy(pq.user_data().data(), ud.c_str(), ud.size() + 1);
  pq.wire_protocol().builtin.readerHistoryMemoryPolicy =
      rtps::PREALLOCATED_WITH_REALLOC_MEMORY_MODE;
  pq.wire_protocol().builtin.writerHistoryMemoryPolicy =
      rtps::PREALLOCATED_WITH_REALLOC_MEMORY_MODE;
  if (localhost == "humble") {
    pq.transport().use_builtin_transports = false;
    auto udp = std::make_shared<eprosima::fastdds::rtps::UDPv4TransportDescriptor>();
    udp->interfaceWhiteList.emplace_back("127.0.0.1");
    pq.transport().user_transports.push_back(udp);
    pq.transport().user_transports.push_back(
        std::make_shared<eprosima::fastdds::rtps::SharedMemTransportDescriptor>());
  } else if (localhost == "jazzy") {
    pq.wire_protocol().builtin.metatrafficMulticastLocatorList.clear();
    rtps::Locator_t any;
    pq.wire_protocol().builtin.metatrafficUnicastLocatorList.push_back(any);
    peers.push_back("127.0.0.1");
  }
  if (peers_range != 4) {
    pq.transport().use_builtin_transports = false;
    auto udp = std::make_shared<eprosima::fastdds::rtps::UDPv4TransportDescriptor>();
    udp->maxInitialPeersRange = peers_range;
    if (localhost == "humble") udp->interfaceWhiteList.emplace_back("127.0.0.1");
    pq.transport().user_transports.clear();
    pq.transport().user_transports.push_back(udp);
    pq.transport().user_transports.push_back(
        std::make_shared<eprosima::fastdds::rtps::SharedMemTransportDescriptor>());
  }
  for (const auto& p : peers) {
    rtps::Locator_t loc;
    eprosima::fastrtps::rtps::IPLocator::setIPv4(loc, p);
    pq.wire_protocol().builtin.initialPeersList.push_back(loc);
  }
  DomainParticipant* dp =
      DomainParticipantFactory::get_instance()->create_participant(domain, pq);
  if (dp == nullptr) {
    std::fputs("ros2_arms: cannot create the participant\n", stderr);
    return 1;
  }
  emit("{\"event\":\"start\",\"wall_ns\":" + std::to_string(wall_ns() - static_cast<long long>(now_s() * 1e9)) +
       ",\"participant\":\"" + guid_hex(dp->guid()) + "\",\"domain\":" +
       std::to_string(domain) + ",\"localhost\":" + jstr(localhost) + ",\"qos\":" + jstr(qos) +
       ",\"t\":" + std::to_string(now_s()) + "}");

  TypeSupport js_type(new RosType<JointState>("sensor_msgs::msg::dds_::JointState_", ser_js,
                                              des_js));
  js_type.register_type(dp);
  Publisher* pub = dp->create_publisher(PUBLISHER_QOS_DEFAULT);
  Subscriber* sub = dp->create_subscriber(SUBSCRIBER_QOS_DEFAULT);

  DataWriterQos wq = pub->get_default_datawriter_qos();  // Fast DDS: reliable, transient local, keep last 1
  if (qos == "sensor") {
    wq.reliability().kind = BEST_EFFORT_RELIABILITY_QOS;
    wq.durability().kind = VOLATILE_DURABILITY_QOS;
    wq.history().kind = KEEP_LAST_HISTORY_QOS;
    wq.history().depth = 5;
  } else if (qos == "default") {
    wq.reliability().kind = RELIABLE_RELIABILITY_QOS;
    wq.durability().kind = VOLATILE_DURABILITY_QOS;
    wq.history().kind = KEEP_LAST_HISTORY_QOS;
    wq.history().depth = 10;
  }
  wq.endpoint().history_memory_policy = rtps::PREALLOCATED_WITH_REALLOC_MEMORY_MODE;
  wq.data_sharing().off();
  wq.publish_mode().kind = SYNCHRONOUS_PUBLISH_MODE;

  struct Arm {
    std::string topic, prefix;
    Topic* t = nullptr;
    DataWriter* w = nullptr;
    WriterListener* l = nullptr;
    long long sent = 0, first_stamp = -1, last_stamp = -1;
  };
  Arm arms[2];
  arms[0].topic = left_topic;
  arms[0].prefix = left_prefix;
  arms[1].topic = right_topic;
  arms[1].prefix = right_prefix;
  for (Arm& a : arms) {
    a.t = dp->create_topic("rt" + a.topic, js_type.get_type_name(), TOPIC_QOS_DEFAULT);
    a.l = new WriterListener("rt" + a.topic);
    a.w = pub->create_datawriter(a.t, wq, a.l, StatusMask::publication_matched());
  }

  StatusListener* sl = nullptr;
  InfoListener* il = nullptr;
  TypeSupport st_type(new RosType<Status>("diagnostic_msgs::msg::dds_::DiagnosticArray_",
                                          nullptr, des_status));
  TypeSupport pei_type(new RosType<ParticipantInfo>(
      "rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_", nullptr, des_pei));
  DataReaderQos rq = sub->get_default_datareader_qos();
  rq.reliability().kind = RELIABLE_RELIABILITY_QOS;
  rq.durability().kind = VOLATILE_DURABILITY_QOS;
  rq.history().kind = KEEP_LAST_HISTORY_QOS;
  rq.history().depth = 100;
  rq.endpoint().history_memory_policy = rtps::PREALLOCATED_WITH_REALLOC_MEMORY_MODE;
  rq.data_sharing().off();
  if (!listen_ns.empty()) {
    st_type.register_type(dp);
    std::string name = "rt" + listen_ns + "/status";
    Topic* t = dp->create_topic(name, st_type.get_type_name(), TOPIC_QOS_DEFAULT);
    sl = new StatusListener(name);
    sub->create_datareader(t, rq, sl, StatusMask::subscription_matched() <<
                                          StatusMask::data_available());
  }
  if (info) {
    pei_type.register_type(dp);
    Topic* t = dp->create_topic("ros_discovery_info", pei_type.get_type_name(), TOPIC_QOS_DEFAULT);
    DataReaderQos iq = rq;
    iq.durability().kind = TRANSIENT_LOCAL_DURABILITY_QOS;  // as rmw_dds_common's readers
    il = new InfoListener();
    sub->create_datareader(t, iq, il, StatusMask::subscription_matched() <<
                                          StatusMask::data_available());
  }

  if (wait_match) {
    while (!stop_flag && (arms[0].l->matched == 0 || arms[1].l->matched == 0))
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  const double period = 1.0 / rate;
  const double t_start = now_s();
  emit("{\"event\":\"publishing\",\"rate\":" + std::to_string(rate) + ",\"seconds\":" +
       std::to_string(seconds) + ",\"wall_ns\":" + std::to_string(wall_ns()) + ",\"t\":" +
       std::to_string(t_start) + "}");
  // each arm on its own thread and timer (as two controller managers), the right one half a
  // period later; absolute deadlines, so the rate does not drift
  auto run_arm = [&](int k) {
    Arm& a = arms[k];
    JointState m;
    for (int j = 1; j <= 7; ++j) m.name.push_back(a.prefix + "_A" + std::to_string(j));
    m.position.assign(7, 0.0);
    m.velocity.assign(7, 0.0);
    m.effort.assign(7, 0.0);
    timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    long long step = static_cast<long long>(period * 1e9);
    long long off = k == 1 ? step / 2 : 0;
    auto add = [](timespec& ts, long long ns) {
      ts.tv_nsec += ns % 1000000000LL;
      ts.tv_sec += ns / 1000000000LL + ts.tv_nsec / 1000000000LL;
      ts.tv_nsec %= 1000000000LL;
    };
    add(next, off);
    double secs = (k == 0 && left_seconds >= 0) ? left_seconds : seconds;
    long long n_max = secs > 0 ? static_cast<long long>(std::llround(secs * rate)) : 0;
    for (long long n = 0; n < n_max && !stop_flag; ++n) {
      clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, nullptr);
      add(next, step);
      long long st = wall_ns();
      m.sec = static_cast<int32_t>(st / 1000000000LL);
      m.nanosec = static_cast<uint32_t>(st % 1000000000LL);
      for (int j = 0; j < 7; ++j) m.position[j] = 0.2 * std::sin(0.5 * n * period + j);
      if (a.w->write(&m)) {
        a.sent++;
        if (a.first_stamp < 0) a.first_stamp = st;
        a.last_stamp = st;
      }
    }
  };
  std::thread th0(run_arm, 0), th1(run_arm, 1);
  th0.join();
  th1.join();
  const double t_end = now_s();
  emit("{\"event\":\"published\",\"t\":" + std::to_string(t_end) + "}");
  for (int i = 0; i < static_cast<int>(linger * 100) && !stop_flag; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));

  std::ostringstream o;
  o << "{\"event\":\"summary\",\"sent\":{\"left\":" << arms[0].sent << ",\"right\":"
    << arms[1].sent << "},\"first_stamp\":{\"left\":" << arms[0].first_stamp << ",\"right\":"
    << arms[1].first_stamp << "},\"last_stamp\":{\"left\":" << arms[0].last_stamp
    << ",\"right\":" << arms[1].last_stamp << "},\"publish_s\":" << (t_end - t_start);
  if (sl != nullptr) {
    std::lock_guard<std::mutex> g(sl->c.mx);
    o << ",\"status\":{\"count\":" << sl->c.n << ",\"first_t\":" << sl->c.first_t
      << ",\"min_stamp_left\":" << sl->c.min_stamp_left
      << ",\"min_stamp_right\":" << sl->c.min_stamp_right << ",\"states\":{";
    bool first = true;
    for (auto& kv : sl->c.states) {
      o << (first ? "" : ",") << jstr(kv.first) << ":" << kv.second;
      first = false;
    }
    o << "},\"faults\":{";
    first = true;
    for (auto& kv : sl->c.faults) {
      o << (first ? "" : ",") << jstr(kv.first) << ":" << kv.second;
      first = false;
    }
    o << "}}";
  }
  o << ",\"t\":" << now_s() << "}";
  emit(o.str());
  dp->delete_contained_entities();
  DomainParticipantFactory::get_instance()->delete_participant(dp);
  return 0;
}

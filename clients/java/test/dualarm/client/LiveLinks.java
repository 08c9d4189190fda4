package dualarm.client;

import java.net.InetAddress;
import java.net.InetSocketAddress;
import java.nio.file.Paths;

/**
 * The closest links from a live monitor of a per-link system: the left controller asks for
 * them ({@link MonitorClient#setWantElements}), the right one does not. Prints one line per
 * accepted answer: {@code arm tick hasElements elementLeft elementRight pairLeft pairRight
 * state raw-q-bits-of-both-arms...} for tests/service/test_java_client.py to recompute.
 *
 * <p>Usage: {@code java -cp build dualarm.client.LiveLinks HOST PORT KEYFILE ROUNDS}
 */
final class LiveLinks {
    private LiveLinks() {
    }

    public static void main(String[] args) throws Exception {
        InetSocketAddress server = new InetSocketAddress(InetAddress.getByName(args[0]),
            Integer.parseInt(args[1]));
        int rounds = Integer.parseInt(args[3]);
        MonitorClient left = new MonitorClient(Arm.LEFT, server,
            KeyFile.load(Paths.get(args[2]), Arm.LEFT), 1.0, -1);
        MonitorClient right = new MonitorClient(Arm.RIGHT, server,
            KeyFile.load(Paths.get(args[2]), Arm.RIGHT), 1.0, -1);
        left.setWantElements(true);
        java.util.Random rng = new java.util.Random(20251217L);
        double[][] last = new double[2][7];
        try {
            for (int i = 0; i < rounds; i++) {
                for (MonitorClient c : new MonitorClient[] {left, right}) {
                    double[] q = new double[7];
                    for (int j = 0; j < 7; j++) {
                        q[j] = 2.0 * rng.nextDouble() - 1.0;
                    }
                    last[c.arm().id()] = q;
                    long seq = c.send(q, null);
                    long deadline = System.nanoTime() + 10_000_000_000L;
                    while (System.nanoTime() < deadline) {
                        StateCommand m = c.receive(0.05);
                        if (m != null && m.seqOf(c.arm()) == seq) {
                            StringBuilder sb = new StringBuilder();
                            sb.append(m.arm()).append(' ').append(m.tick()).append(' ')
                                .append(m.hasElements()).append(' ').append(m.elementLeft())
                                .append(' ').append(m.elementRight()).append(' ')
                                .append(m.pairLeft()).append(' ').append(m.pairRight())
                                .append(' ').append(m.stateName());
                            for (double[] a : last) {
                                for (double v : a) {
                                    sb.append(' ').append(Long.toHexString(
                                        Double.doubleToRawLongBits(v)));
                                }
                            }
                            System.out.println(sb);
                            break;
                        }
                    }
                }
            }
        } finally {
            left.close();
            right.close();
        }
    }
}
